//! Facts about OXE datasets that no file records: their control rates.
//!
//! Sources (formats-rlds.md §9): RoboticsDiffusionTransformer's `dataset_control_freq.json`
//! and LeRobot's OXE `configs.yaml`, both derived from the OXE dataset spreadsheet. Where
//! they disagree the entry says so. A manifest's `control_hz` always wins.

use crate::time::Rate;

/// One registry entry: dataset name, rate as written (exact decimal), and a note.
struct Entry {
    name: &'static str,
    hz: &'static str,
    note: &'static str,
}

const fn e(name: &'static str, hz: &'static str) -> Entry {
    Entry { name, hz, note: "" }
}

#[rustfmt::skip]
const ENTRIES: &[Entry] = &[
    e("fractal20220817_data", "3"),
    e("kuka", "10"),
    e("bridge", "5"),
    e("bridge_orig", "5"),
    e("bridge_dataset", "5"),
    e("taco_play", "15"),
    e("jaco_play", "10"),
    e("berkeley_cable_routing", "10"),
    e("roboturk", "10"),
    e("nyu_door_opening_surprising_effectiveness", "3"),
    e("viola", "20"),
    e("berkeley_autolab_ur5", "5"),
    e("toto", "30"),
    e("language_table", "10"),
    e("columbia_cairlab_pusht_real", "10"),
    e("stanford_kuka_multimodal_dataset_converted_externally_to_rlds", "20"),
    e("stanford_hydra_dataset_converted_externally_to_rlds", "10"),
    e("austin_buds_dataset_converted_externally_to_rlds", "20"),
    e("austin_sailor_dataset_converted_externally_to_rlds", "20"),
    e("austin_sirius_dataset_converted_externally_to_rlds", "20"),
    e("utaustin_mutex", "20"),
    e("maniskill_dataset_converted_externally_to_rlds", "20"),
    e("furniture_bench_dataset_converted_externally_to_rlds", "10"),
    e("ucsd_kitchen_dataset_converted_externally_to_rlds", "2"),
    e("ucsd_pick_and_place_dataset_converted_externally_to_rlds", "3"),
    e("iamlab_cmu_pickup_insert_converted_externally_to_rlds", "20"),
    e("bc_z", "10"),
    e("berkeley_fanuc_manipulation", "10"),
    e("cmu_stretch", "10"),
    e("nyu_franka_play_dataset_converted_externally_to_rlds", "3"),
    e("droid", "15"),
    e("fmb", "10"),
    e("robo_set", "5"),
    e("aloha_mobile", "50"),
    Entry { name: "dobbe", hz: "3.75", note: "LeRobot says 3.75 Hz, RDT says 30 Hz; set control_hz in the manifest if you know better" },
    e("berkeley_mvp_converted_externally_to_rlds", "5"),
    e("berkeley_rpt_converted_externally_to_rlds", "30"),
    e("kaist_nonprehensile_converted_externally_to_rlds", "10"),
    e("tokyo_u_lsmo_converted_externally_to_rlds", "10"),
    e("dlr_sara_pour_converted_externally_to_rlds", "10"),
    e("dlr_sara_grid_clamp_converted_externally_to_rlds", "10"),
    e("dlr_edan_shared_control_converted_externally_to_rlds", "5"),
    e("asu_table_top_converted_externally_to_rlds", "12.5"),
    e("stanford_robocook_converted_externally_to_rlds", "5"),
    e("eth_agent_affordances", "66.6"),
    e("imperialcollege_sawyer_wrist_cam", "10"),
    e("uiuc_d3field", "1"),
    e("cmu_play_fusion", "5"),
    e("berkeley_gnm_recon", "3"),
    e("berkeley_gnm_cory_hall", "5"),
    e("berkeley_gnm_sac_son", "10"),
    e("robo_net", "1"),
    e("utokyo_pr2_opening_fridge_converted_externally_to_rlds", "10"),
    e("utokyo_pr2_tabletop_manipulation_converted_externally_to_rlds", "10"),
    e("utokyo_xarm_pick_and_place_converted_externally_to_rlds", "10"),
    e("utokyo_xarm_bimanual_converted_externally_to_rlds", "10"),
    e("utokyo_saytap_converted_externally_to_rlds", "10"),
    e("qut_dexterous_manpulation", "30"),
];

/// Where a control rate came from, for reports.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum RateSource {
    /// Set in the manifest (line given) or on the command line.
    Manifest { line: Option<u64> },
    /// Built-in OXE registry, under this dataset name.
    Registry { name: String, note: String },
}

impl std::fmt::Display for RateSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RateSource::Manifest { line: Some(l) } => write!(f, "manifest line {l}"),
            RateSource::Manifest { line: None } => write!(f, "command line"),
            RateSource::Registry { name, note } if note.is_empty() => {
                write!(f, "OXE registry ({name})")
            }
            RateSource::Registry { name, note } => write!(f, "OXE registry ({name}; {note})"),
        }
    }
}

/// The registry's rate for a dataset name, if it knows one.
pub fn lookup(name: &str) -> Option<(Rate, RateSource)> {
    let entry = ENTRIES.iter().find(|e| e.name == name)?;
    let rate = entry.hz.parse().ok()?;
    Some((
        rate,
        RateSource::Registry {
            name: entry.name.to_string(),
            note: entry.note.to_string(),
        },
    ))
}

/// Every dataset the registry knows, sorted, with its rate.
pub fn known() -> Vec<(&'static str, Rate)> {
    let mut v: Vec<_> = ENTRIES
        .iter()
        .filter_map(|e| Some((e.name, e.hz.parse().ok()?)))
        .collect();
    v.sort();
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_entry_parses_and_names_are_unique() {
        assert_eq!(known().len(), ENTRIES.len());
        let mut names: Vec<_> = ENTRIES.iter().map(|e| e.name).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), ENTRIES.len());
    }

    #[test]
    fn non_integer_rates_are_exact() {
        assert_eq!(
            lookup("asu_table_top_converted_externally_to_rlds")
                .unwrap()
                .0,
            Rate::new(25, 2).unwrap()
        );
        assert_eq!(lookup("dobbe").unwrap().0, Rate::new(15, 4).unwrap());
        assert_eq!(lookup("bridge_dataset").unwrap().0, Rate::hz(5));
        assert!(lookup("not_a_dataset").is_none());
    }
}
