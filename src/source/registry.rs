//! Facts about OXE datasets that no file records (control rates) or that a user should not have to find by trial (versions, main camera, state and action keys, quirks).
//!
//! Sources (formats-rlds.md §9): RoboticsDiffusionTransformer's `dataset_control_freq.json`
//! and LeRobot's OXE `configs.yaml`, both derived from the OXE dataset spreadsheet. Where
//! they disagree the entry says so. A manifest's `control_hz` always wins.

use crate::time::Rate;

/// One OXE dataset: what no file records (its control rate) and what its files hold that
/// a user should not have to find by trial (versions, the main camera, state and action
/// keys, quirks). Keys are step-relative (`observation/image`, `action/world_vector`).
#[derive(Debug, Clone, serde::Serialize)]
pub struct Entry {
    pub name: &'static str,
    /// TFDS versions published in the OXE bucket (`gs://gresearch/robotics/NAME/VERSION`).
    pub versions: &'static [&'static str],
    /// The control rate as an exact decimal.
    pub hz: &'static str,
    /// Where the rate comes from, and where sources disagree, both.
    pub hz_source: &'static str,
    /// RGB camera keys, the main third-person view first (the default fed to the model).
    pub cameras: &'static [&'static str],
    /// Depth or other non-RGB image keys (never fed to the model).
    pub depth: &'static [&'static str],
    pub state: &'static [&'static str],
    pub action: &'static [&'static str],
    /// Where the instruction is: `language_instruction` (per step) or
    /// `observation/natural_language_instruction`, or a note.
    pub language: &'static str,
    pub quirks: &'static str,
}

const RDT_LEROBOT: &str = "RDT dataset_control_freq.json and LeRobot openx configs.yaml agree";
const RDT: &str = "RDT dataset_control_freq.json (not in the inventory of keys)";
const FRACTAL_ACTION: &[&str] = &[
    "action/world_vector",
    "action/rotation_delta",
    "action/gripper_closedness_action",
    "action/base_displacement_vector",
    "action/base_displacement_vertical_rotation",
    "action/terminate_episode",
];
const O: &str = "observation/natural_language_instruction";
const S: &str = "language_instruction";

#[allow(clippy::too_many_arguments)]
const fn d(
    name: &'static str,
    versions: &'static [&'static str],
    hz: &'static str,
    cameras: &'static [&'static str],
    depth: &'static [&'static str],
    state: &'static [&'static str],
    action: &'static [&'static str],
    language: &'static str,
    quirks: &'static str,
) -> Entry {
    Entry {
        name,
        versions,
        hz,
        hz_source: RDT_LEROBOT,
        cameras,
        depth,
        state,
        action,
        language,
        quirks,
    }
}

/// A dataset known only by its rate (RDT's table): keys not inventoried here.
const fn r(name: &'static str, hz: &'static str) -> Entry {
    Entry {
        name,
        versions: &[],
        hz,
        hz_source: RDT,
        cameras: &[],
        depth: &[],
        state: &[],
        action: &[],
        language: "",
        quirks: "",
    }
}

/// The OXE release, from formats-rlds.md §9: versions, keys and actions from an inventory
/// of a full OXE mirror's features.json cross-checked with TFDS's rtx.py and catalog;
/// rates from RDT's dataset_control_freq.json and LeRobot's openx configs.yaml.
#[rustfmt::skip]
const ENTRIES: &[Entry] = &[
    d("fractal20220817_data", &["0.1.0"], "3", &["observation/image"], &[], &["observation/base_pose_tool_reached", "observation/gripper_closed"], FRACTAL_ACTION, O, "RT-1 (Google robot); action is a dict"),
    d("kuka", &["0.1.0"], "10", &["observation/image"], &[], &["observation/clip_function_input/base_pose_tool_reached", "observation/gripper_closed"], FRACTAL_ACTION, O, "QT-Opt grasping; action dict as fractal's"),
    d("bridge", &["0.1.0"], "5", &["observation/image"], &[], &["observation/state"], &["action/world_vector", "action/rotation_delta", "action/open_gripper", "action/terminate_episode"], O, "the OXE copy of Bridge; images have no encodingFormat (PNG); top-level episode_id"),
    d("bridge_orig", &["1.0.0"], "5", &["observation/image_0", "observation/image_1", "observation/image_2", "observation/image_3"], &[], &["observation/state"], &["action"], S, "the Berkeley copy (as bridge_dataset) under OpenVLA's name"),
    d("bridge_dataset", &["1.0.0"], "5", &["observation/image_0", "observation/image_1", "observation/image_2", "observation/image_3"], &[], &["observation/state"], &["action"], S, "image_3 is often an all-black placeholder and has_image_k flags are all 0; is_last never set on truncated episodes"),
    d("taco_play", &["0.1.0"], "15", &["observation/rgb_static", "observation/rgb_gripper"], &["observation/depth_static", "observation/depth_gripper"], &["observation/robot_obs"], &["action/actions", "action/rel_actions_world", "action/rel_actions_gripper", "action/terminate_episode"], O, "depth views are float32 tensors"),
    d("jaco_play", &["0.1.0"], "10", &["observation/image", "observation/image_wrist"], &[], &["observation/end_effector_cartesian_pos", "observation/joint_pos"], &["action/world_vector", "action/gripper_closedness_action", "action/terminate_episode"], O, ""),
    d("berkeley_cable_routing", &["0.1.0"], "10", &["observation/image", "observation/top_image", "observation/wrist45_image", "observation/wrist225_image"], &[], &["observation/robot_state"], &["action/world_vector", "action/rotation_delta", "action/terminate_episode"], O, ""),
    d("roboturk", &["0.1.0"], "10", &["observation/front_rgb"], &[], &[], &["action/world_vector", "action/rotation_delta", "action/gripper_closedness_action", "action/terminate_episode"], O, "no proprioception"),
    d("nyu_door_opening_surprising_effectiveness", &["0.1.0"], "3", &["observation/image"], &[], &[], &["action/world_vector", "action/rotation_delta", "action/gripper_closedness_action", "action/terminate_episode"], O, "no proprioception"),
    d("viola", &["0.1.0"], "20", &["observation/agentview_rgb", "observation/eye_in_hand_rgb"], &[], &["observation/joint_states", "observation/gripper_states", "observation/ee_states"], &["action/world_vector", "action/rotation_delta", "action/gripper_closedness_action", "action/terminate_episode"], O, ""),
    d("berkeley_autolab_ur5", &["0.1.0"], "5", &["observation/image", "observation/hand_image"], &["observation/image_with_depth"], &["observation/robot_state"], &["action/world_vector", "action/rotation_delta", "action/gripper_closedness_action", "action/terminate_episode"], O, "image_with_depth is a float32 depth image"),
    d("toto", &["0.1.0"], "30", &["observation/image"], &[], &["observation/state"], &["action/world_vector", "action/rotation_delta", "action/open_gripper", "action/terminate_episode"], O, ""),
    d("language_table", &["0.1.0"], "10", &["observation/rgb"], &[], &["observation/effector_translation"], &["action"], "observation/instruction (int32[512], UTF-8 codes)", "the instruction is encoded as integers, not text"),
    d("columbia_cairlab_pusht_real", &["0.1.0"], "10", &["observation/image", "observation/wrist_image"], &[], &["observation/robot_state"], &["action/world_vector", "action/rotation_delta", "action/gripper_closedness_action", "action/terminate_episode"], O, ""),
    d("stanford_kuka_multimodal_dataset_converted_externally_to_rlds", &["0.1.0"], "20", &["observation/image"], &["observation/depth_image"], &["observation/ee_position", "observation/ee_orientation"], &["action"], S, ""),
    d("stanford_hydra_dataset_converted_externally_to_rlds", &["0.1.0"], "10", &["observation/image", "observation/wrist_image"], &[], &["observation/state"], &["action"], S, ""),
    d("austin_buds_dataset_converted_externally_to_rlds", &["0.1.0"], "20", &["observation/image", "observation/wrist_image"], &[], &["observation/state"], &["action"], S, ""),
    d("austin_sailor_dataset_converted_externally_to_rlds", &["0.1.0"], "20", &["observation/image", "observation/wrist_image"], &[], &["observation/state"], &["action"], S, ""),
    d("austin_sirius_dataset_converted_externally_to_rlds", &["0.1.0"], "20", &["observation/image", "observation/wrist_image"], &[], &["observation/state"], &["action"], S, ""),
    d("utaustin_mutex", &["0.1.0"], "20", &["observation/image", "observation/wrist_image"], &[], &["observation/state"], &["action"], S, ""),
    d("maniskill_dataset_converted_externally_to_rlds", &["0.1.0"], "20", &["observation/image", "observation/wrist_image"], &["observation/depth", "observation/wrist_depth"], &["observation/state", "observation/tcp_pose"], &["action"], S, "simulation; depth views are uint16 PNG"),
    d("furniture_bench_dataset_converted_externally_to_rlds", &["0.1.0"], "10", &["observation/image", "observation/wrist_image"], &[], &["observation/state"], &["action"], S, ""),
    d("ucsd_kitchen_dataset_converted_externally_to_rlds", &["0.1.0"], "2", &["observation/image"], &[], &["observation/state"], &["action"], S, ""),
    d("ucsd_pick_and_place_dataset_converted_externally_to_rlds", &["0.1.0"], "3", &["observation/image"], &[], &["observation/state"], &["action"], S, ""),
    d("iamlab_cmu_pickup_insert_converted_externally_to_rlds", &["0.1.0"], "20", &["observation/image", "observation/wrist_image"], &[], &["observation/state"], &["action"], S, ""),
    d("bc_z", &["0.1.0"], "10", &["observation/image"], &[], &["observation/present/xyz", "observation/present/axis_angle", "observation/present/sensed_close"], &["action/future/xyz_residual", "action/future/axis_angle_residual", "action/future/target_close"], O, "actions are 10-step future chunks"),
    d("berkeley_fanuc_manipulation", &["0.1.0"], "10", &["observation/image", "observation/wrist_image"], &[], &["observation/state", "observation/end_effector_state"], &["action"], S, ""),
    d("cmu_stretch", &["0.1.0"], "10", &["observation/image"], &[], &["observation/state"], &["action"], S, ""),
    d("nyu_franka_play_dataset_converted_externally_to_rlds", &["0.1.0"], "3", &["observation/image", "observation/image_additional_view"], &["observation/depth", "observation/depth_additional_view"], &["observation/state"], &["action"], S, ""),
    d("droid", &["1.0.1"], "15", &["observation/exterior_image_1_left", "observation/exterior_image_2_left", "observation/wrist_image_left"], &[], &["observation/cartesian_position", "observation/gripper_position", "observation/joint_position"], &["action", "action_dict"], S, "state and action are float64; three instruction keys (language_instruction, _2, _3)"),
    d("fmb", &["0.0.1"], "10", &["observation/image_side_1", "observation/image_side_2", "observation/image_wrist_1", "observation/image_wrist_2"], &["observation/image_side_1_depth", "observation/image_side_2_depth", "observation/image_wrist_1_depth", "observation/image_wrist_2_depth"], &["observation/eef_pose", "observation/joint_pos"], &["action"], S, ""),
    d("robo_set", &["0.0.1"], "5", &["observation/image_left", "observation/image_right", "observation/image_top", "observation/image_wrist"], &[], &["observation/state", "observation/state_velocity"], &["action"], S, ""),
    d("aloha_mobile", &["0.0.1"], "50", &["observation/cam_high", "observation/cam_left_wrist", "observation/cam_right_wrist"], &[], &["observation/state"], &["action"], S, "bimanual; 16-dim state"),
    Entry { name: "dobbe", versions: &["0.0.1"], hz: "3.75", hz_source: "LeRobot configs.yaml says 3.75 Hz, RDT says 30 Hz: set control_hz in the manifest if you know better", cameras: &["observation/wrist_image"], depth: &[], state: &["observation/state", "observation/xyz", "observation/rot", "observation/quat", "observation/gripper"], action: &["action"], language: S, quirks: "only a wrist camera: no third-person view" },
    r("berkeley_mvp_converted_externally_to_rlds", "5"),
    r("berkeley_rpt_converted_externally_to_rlds", "30"),
    r("kaist_nonprehensile_converted_externally_to_rlds", "10"),
    r("tokyo_u_lsmo_converted_externally_to_rlds", "10"),
    r("dlr_sara_pour_converted_externally_to_rlds", "10"),
    r("dlr_sara_grid_clamp_converted_externally_to_rlds", "10"),
    r("dlr_edan_shared_control_converted_externally_to_rlds", "5"),
    r("asu_table_top_converted_externally_to_rlds", "12.5"),
    r("stanford_robocook_converted_externally_to_rlds", "5"),
    r("eth_agent_affordances", "66.6"),
    r("imperialcollege_sawyer_wrist_cam", "10"),
    r("uiuc_d3field", "1"),
    r("cmu_play_fusion", "5"),
    r("berkeley_gnm_recon", "3"),
    r("berkeley_gnm_cory_hall", "5"),
    r("berkeley_gnm_sac_son", "10"),
    r("robo_net", "1"),
    r("utokyo_pr2_opening_fridge_converted_externally_to_rlds", "10"),
    r("utokyo_pr2_tabletop_manipulation_converted_externally_to_rlds", "10"),
    r("utokyo_xarm_pick_and_place_converted_externally_to_rlds", "10"),
    r("utokyo_xarm_bimanual_converted_externally_to_rlds", "10"),
    r("utokyo_saytap_converted_externally_to_rlds", "10"),
    r("qut_dexterous_manpulation", "30"),
];

/// Every dataset the registry knows, in table order.
pub fn entries() -> &'static [Entry] {
    ENTRIES
}

/// The registry's entry for a dataset name.
pub fn entry(name: &str) -> Option<&'static Entry> {
    ENTRIES.iter().find(|e| e.name == name)
}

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
            note: if entry.hz_source.starts_with("RDT ") {
                String::new()
            } else {
                entry.hz_source.to_string()
            },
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
    fn main_cameras_are_rgb_views_and_keys_are_step_relative() {
        for e in ENTRIES {
            for k in e.cameras.iter().chain(e.depth).chain(e.state) {
                assert!(k.starts_with("observation/"), "{}: {k}", e.name);
            }
            for k in e.action {
                assert!(k.starts_with("action"), "{}: {k}", e.name);
            }
            // A depth view is never the main camera.
            assert!(e.cameras.iter().all(|c| !e.depth.contains(c)), "{}", e.name);
            for v in e.versions {
                assert_eq!(v.split('.').count(), 3, "{}: version {v}", e.name);
            }
        }
        assert_eq!(
            entry("droid").unwrap().cameras[0],
            "observation/exterior_image_1_left"
        );
        assert!(entry("dobbe").unwrap().hz_source.contains("30 Hz"));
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
