//! Facts about OXE datasets that no file records (control rates, robots and their masses) or that a user should not have to find by trial (versions, main camera, state and action keys, quirks, published sizes).
//!
//! Sources (docs/registry.md): RoboticsDiffusionTransformer's `dataset_control_freq.json`
//! and LeRobot's OXE `configs.yaml`, both derived from the OXE dataset spreadsheet, and the
//! spreadsheet's own column where they have no rate. Where they disagree the entry says so.
//! A manifest's `control_hz` always wins. Episode counts, shards and sizes per split come
//! from the builds' own `dataset_info.json` (`PUBLISHED_SOURCE`); robots and masses name
//! their sources (`ROBOT_SOURCE`, [`RobotMass::source`]).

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
const RDT: &str = "RDT dataset_control_freq.json; cameras from OpenVLA's OXE configs (image_obs_keys, via openx2lerobot), not the inventory of keys";
/// The OXE dataset spreadsheet's "Control Frequency" column, for builds RDT's and
/// LeRobot's tables leave out (openx2lerobot's configs agree for the three they have).
const SPREADSHEET: &str = "the OXE dataset spreadsheet's control frequency, as transcribed in freekatz/Awesome-Embodied-AI-Datasets datasets/*/info.yaml and in openx2lerobot configs.py where it has the dataset; cameras from OpenVLA's OXE configs";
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

/// A dataset outside the inventory of keys: its rate with its source, and the camera
/// views OpenVLA's OXE configs name for it (primary, secondary, wrist), where they name any.
const fn k(
    name: &'static str,
    versions: &'static [&'static str],
    hz: &'static str,
    hz_source: &'static str,
    cameras: &'static [&'static str],
    depth: &'static [&'static str],
    quirks: &'static str,
) -> Entry {
    Entry {
        name,
        versions,
        hz,
        hz_source,
        cameras,
        depth,
        state: &[],
        action: &[],
        language: "",
        quirks,
    }
}

/// The OXE release, from docs/registry.md: versions, keys and actions from an inventory
/// of a full OXE mirror's features.json cross-checked with TFDS's rtx.py and catalog;
/// rates from RDT's dataset_control_freq.json and LeRobot's openx configs.yaml, or the OXE
/// spreadsheet where they have none.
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
    k("berkeley_mvp_converted_externally_to_rlds", &["0.1.0"], "5", RDT, &["observation/hand_image"], &[], "only a wrist camera (hand_image): no third-person view"),
    k("berkeley_rpt_converted_externally_to_rlds", &["0.1.0"], "30", RDT, &["observation/hand_image"], &[], "only a wrist camera (hand_image): no third-person view"),
    k("kaist_nonprehensile_converted_externally_to_rlds", &["0.1.0"], "10", RDT, &["observation/image"], &[], ""),
    k("tokyo_u_lsmo_converted_externally_to_rlds", &["0.1.0"], "10", RDT, &["observation/image"], &[], ""),
    k("dlr_sara_pour_converted_externally_to_rlds", &["0.1.0"], "10", RDT, &["observation/image"], &[], ""),
    k("dlr_sara_grid_clamp_converted_externally_to_rlds", &["0.1.0"], "10", RDT, &["observation/image"], &[], ""),
    k("dlr_edan_shared_control_converted_externally_to_rlds", &["0.1.0"], "5", RDT, &["observation/image"], &[], ""),
    k("asu_table_top_converted_externally_to_rlds", &["0.1.0"], "12.5", RDT, &["observation/image"], &[], ""),
    k("stanford_robocook_converted_externally_to_rlds", &["0.1.0"], "5", RDT, &["observation/image_1", "observation/image_2"], &["observation/depth_1", "observation/depth_2"], ""),
    k("eth_agent_affordances", &["0.1.0"], "66.6", RDT, &[], &[], ""),
    k("imperialcollege_sawyer_wrist_cam", &["0.1.0"], "10", RDT, &["observation/image", "observation/wrist_image"], &[], ""),
    k("uiuc_d3field", &["0.1.0"], "1", RDT, &["observation/image_1", "observation/image_2"], &["observation/depth_1", "observation/depth_2"], ""),
    k("cmu_play_fusion", &["0.1.0"], "5", RDT, &["observation/image"], &[], ""),
    k("berkeley_gnm_recon", &["0.1.0"], "3", RDT, &["observation/image"], &[], "wheeled robot (navigation): image is its forward camera"),
    k("berkeley_gnm_cory_hall", &["0.1.0"], "5", RDT, &["observation/image"], &[], "wheeled robot (navigation): image is its forward camera"),
    k("berkeley_gnm_sac_son", &["0.1.0"], "10", RDT, &["observation/image"], &[], "wheeled robot (navigation): image is its forward camera"),
    k("robo_net", &["0.1.0"], "1", RDT, &["observation/image", "observation/image1"], &[], "several robots in one build"),
    k("utokyo_pr2_opening_fridge_converted_externally_to_rlds", &["0.1.0"], "10", RDT, &["observation/image"], &[], ""),
    k("utokyo_pr2_tabletop_manipulation_converted_externally_to_rlds", &["0.1.0"], "10", RDT, &["observation/image"], &[], ""),
    k("utokyo_xarm_pick_and_place_converted_externally_to_rlds", &["0.1.0"], "10", RDT, &["observation/image", "observation/image2", "observation/hand_image"], &[], ""),
    k("utokyo_xarm_bimanual_converted_externally_to_rlds", &["0.1.0"], "10", RDT, &["observation/image"], &[], ""),
    k("utokyo_saytap_converted_externally_to_rlds", &["0.1.0"], "10", "RDT dataset_control_freq.json says 10 Hz, the OXE spreadsheet (freekatz/Awesome-Embodied-AI-Datasets datasets/Saytap/info.yaml) says 50 Hz: set control_hz in the manifest if you know better", &[], &[], "quadruped: walking, no manipulation"),
    k("qut_dexterous_manpulation", &["0.1.0"], "30", RDT, &[], &[], ""),
    k("cmu_franka_exploration_dataset_converted_externally_to_rlds", &["0.1.0"], "10", SPREADSHEET, &["observation/highres_image"], &[], ""),
    k("cmu_playing_with_food", &["1.0.0"], "10", SPREADSHEET, &["observation/image", "observation/finger_vision_1"], &[], ""),
    k("conq_hose_manipulation", &["0.0.1"], "30", SPREADSHEET, &[], &[], "mobile manipulator (the spreadsheet's morphology)"),
    k("io_ai_tech", &["0.0.1"], "30", SPREADSHEET, &[], &[], "human demonstrations (the spreadsheet's morphology: Human)"),
    k("mimic_play", &["0.0.1"], "15", SPREADSHEET, &[], &[], "no language instruction (per the spreadsheet)"),
    k("nyu_rot_dataset_converted_externally_to_rlds", &["0.1.0"], "3", SPREADSHEET, &["observation/image"], &[], ""),
    k("plex_robosuite", &["0.0.1"], "20", SPREADSHEET, &[], &[], "no language instruction (per the spreadsheet)"),
    k("robot_vqa", &["0.1.0"], "10", SPREADSHEET, &[], &[], "three embodiments: a robot, a human, a human with a grasping tool (per the spreadsheet)"),
    k("spoc", &["0.0.1"], "10", SPREADSHEET, &[], &[], "scripted language augmented by LLMs (per the spreadsheet)"),
    k("usc_cloth_sim_converted_externally_to_rlds", &["0.1.0"], "10", SPREADSHEET, &[], &[], "no language instruction (per the spreadsheet)"),
];

/// Builds of the release with no control rate, and why: the OXE spreadsheet's own words.
const NO_RATE: &[(&str, &str)] = &[
    ("stanford_mask_vit_converted_externally_to_rlds", "the OXE spreadsheet: \"N/A, actions are run until robot comes to rest near the target position (quasistatic assumption)\""),
    ("tidybot", "the OXE spreadsheet gives no control frequency"),
    ("vima_converted_externally_to_rlds", "the OXE spreadsheet: \"N/A due to use of primitive skills\""),
];

/// Why a build of the release has no rate in the registry, when a source says.
pub fn no_rate(name: &str) -> Option<&'static str> {
    NO_RATE.iter().find(|n| n.0 == name).map(|n| n.1)
}

/// Where the published split figures come from.
pub const PUBLISHED_SOURCE: &str = "each build's dataset_info.json, as listed by the inventory of a full OXE mirror (felixmin/high-level-robot-planner docs/openx_local_dataset_inventory.md, docs/registry.md); sizes are TFDS's numBytes in binary units";

/// Where BridgeData V2's figures come from. No copy of Berkeley's `dataset_info.json` was
/// at hand, so each figure is taken from a public count of the same build and says which.
pub const BRIDGE_SOURCE: &str = "not its dataset_info.json, which was not at hand, but public counts of the same build: train 53192 episodes as converted by IPEC-COMMUNITY/bridge_orig_lerobot (any4lerobot's openx_rlds.py reads split train only); all splits 60064 episodes by the num_trajectories of OpenVLA's released bridge_orig statistics (counted over split all), so val 6872; shards from the file names (-of-01024, -of-00128); bytes: OpenVLA's README gives 124 GB for the whole build, divided here between the splits by shard count";

/// A build as its `dataset_info.json` describes it: per split, its episodes, shards and
/// size, and where the figures were read.
#[derive(Debug, Clone, Copy)]
pub struct Published {
    pub name: &'static str,
    pub version: &'static str,
    /// (split, episodes, shards, size as published: "340.85 GiB").
    pub splits: &'static [(&'static str, u64, u64, &'static str)],
    /// `PUBLISHED_SOURCE`, or the sources of a build whose `dataset_info.json` was not read.
    pub source: &'static str,
}

impl Published {
    /// The figures of `splits` (every split when it is empty), in table order.
    pub fn splits_of<'a>(
        &'a self,
        splits: &'a [String],
    ) -> impl Iterator<Item = &'a (&'static str, u64, u64, &'static str)> + 'a {
        self.splits
            .iter()
            .filter(move |s| splits.is_empty() || splits.iter().any(|x| x == s.0))
    }

    /// Whether the figures are the build's own `dataset_info.json`.
    pub fn from_dataset_info(&self) -> bool {
        self.source == PUBLISHED_SOURCE
    }
}

const fn p(
    name: &'static str,
    version: &'static str,
    splits: &'static [(&'static str, u64, u64, &'static str)],
) -> Published {
    Published {
        name,
        version,
        splits,
        source: PUBLISHED_SOURCE,
    }
}

/// Berkeley's BridgeData V2 build, under both of its names (`BRIDGE_SOURCE`).
const fn bridge(name: &'static str) -> Published {
    Published {
        name,
        version: "1.0.0",
        splits: &[
            ("train", 53192, 1024, "110.2 GB"),
            ("val", 6872, 128, "13.8 GB"),
        ],
        source: BRIDGE_SOURCE,
    }
}

/// The builds of the OXE bucket with their published figures (`PUBLISHED_SOURCE`).
#[rustfmt::skip]
const PUBLISHED: &[Published] = &[
    p("aloha_mobile", "0.0.1", &[("train", 276, 166, "47.83 GiB")]),
    p("asu_table_top_converted_externally_to_rlds", "0.1.0", &[("train", 110, 8, "737.60 MiB")]),
    p("austin_buds_dataset_converted_externally_to_rlds", "0.1.0", &[("train", 50, 16, "1.49 GiB")]),
    p("austin_sailor_dataset_converted_externally_to_rlds", "0.1.0", &[("train", 240, 109, "18.85 GiB")]),
    p("austin_sirius_dataset_converted_externally_to_rlds", "0.1.0", &[("train", 559, 64, "6.55 GiB")]),
    p("bc_z", "0.1.0", &[("train", 39350, 1024, "73.25 GiB"), ("val", 3914, 64, "7.29 GiB")]),
    p("berkeley_autolab_ur5", "0.1.0", &[("test", 104, 50, "7.93 GiB"), ("train", 896, 412, "68.46 GiB")]),
    p("berkeley_cable_routing", "0.1.0", &[("test", 165, 4, "463.14 MiB"), ("train", 1482, 64, "4.22 GiB")]),
    p("berkeley_fanuc_manipulation", "0.1.0", &[("train", 415, 124, "8.85 GiB")]),
    p("berkeley_gnm_cory_hall", "0.1.0", &[("train", 7331, 16, "1.39 GiB")]),
    p("berkeley_gnm_recon", "0.1.0", &[("train", 11834, 256, "18.73 GiB")]),
    p("berkeley_gnm_sac_son", "0.1.0", &[("train", 2955, 64, "7.00 GiB")]),
    p("berkeley_mvp_converted_externally_to_rlds", "0.1.0", &[("train", 480, 124, "12.34 GiB")]),
    p("berkeley_rpt_converted_externally_to_rlds", "0.1.0", &[("train", 908, 441, "40.64 GiB")]),
    p("bridge", "0.1.0", &[("test", 3475, 512, "46.65 GiB"), ("train", 25460, 1024, "340.85 GiB")]),
    bridge("bridge_dataset"),
    bridge("bridge_orig"),
    p("cmu_franka_exploration_dataset_converted_externally_to_rlds", "0.1.0", &[("train", 199, 8, "602.24 MiB")]),
    p("cmu_play_fusion", "0.1.0", &[("train", 576, 64, "6.68 GiB")]),
    p("cmu_playing_with_food", "1.0.0", &[("train", 4200, 1024, "259.30 GiB")]),
    p("cmu_stretch", "0.1.0", &[("train", 135, 8, "728.06 MiB")]),
    p("columbia_cairlab_pusht_real", "0.1.0", &[("test", 14, 4, "296.78 MiB"), ("train", 122, 32, "2.51 GiB")]),
    p("conq_hose_manipulation", "0.0.1", &[("train", 113, 32, "2.07 GiB"), ("val", 26, 8, "656.21 MiB")]),
    p("dlr_edan_shared_control_converted_externally_to_rlds", "0.1.0", &[("train", 104, 29, "3.09 GiB")]),
    p("dlr_sara_grid_clamp_converted_externally_to_rlds", "0.1.0", &[("train", 107, 16, "1.65 GiB")]),
    p("dlr_sara_pour_converted_externally_to_rlds", "0.1.0", &[("train", 100, 31, "2.92 GiB")]),
    p("dobbe", "0.0.1", &[("train", 5208, 256, "21.10 GiB")]),
    p("droid", "1.0.1", &[("train", 95658, 2048, "1.70 TiB")]),
    p("eth_agent_affordances", "0.1.0", &[("train", 118, 53, "17.27 GiB")]),
    p("fmb", "0.0.1", &[("train", 8611, 2017, "1.17 TiB")]),
    p("fractal20220817_data", "0.1.0", &[("train", 87212, 1024, "111.07 GiB")]),
    p("furniture_bench_dataset_converted_externally_to_rlds", "0.1.0", &[("train", 5100, 1016, "115.00 GiB")]),
    p("iamlab_cmu_pickup_insert_converted_externally_to_rlds", "0.1.0", &[("train", 631, 369, "50.29 GiB")]),
    p("imperialcollege_sawyer_wrist_cam", "0.1.0", &[("train", 170, 1, "81.87 MiB")]),
    p("io_ai_tech", "0.0.1", &[("train", 3847, 1001, "89.33 GiB")]),
    p("jaco_play", "0.1.0", &[("test", 109, 8, "957.31 MiB"), ("train", 976, 128, "8.30 GiB")]),
    p("kaist_nonprehensile_converted_externally_to_rlds", "0.1.0", &[("train", 201, 101, "11.71 GiB")]),
    p("kuka", "0.1.0", &[("train", 580392, 1024, "778.02 GiB")]),
    p("language_table", "0.1.0", &[("train", 442226, 1024, "399.87 GiB")]),
    p("maniskill_dataset_converted_externally_to_rlds", "0.1.0", &[("train", 30213, 1024, "151.05 GiB")]),
    p("mimic_play", "0.0.1", &[("train", 378, 64, "7.13 GiB")]),
    p("nyu_door_opening_surprising_effectiveness", "0.1.0", &[("test", 49, 8, "862.90 MiB"), ("train", 435, 64, "6.28 GiB")]),
    p("nyu_franka_play_dataset_converted_externally_to_rlds", "0.1.0", &[("train", 365, 32, "3.98 GiB"), ("val", 91, 16, "1.20 GiB")]),
    p("nyu_rot_dataset_converted_externally_to_rlds", "0.1.0", &[("train", 14, 1, "5.33 MiB")]),
    p("plex_robosuite", "0.0.1", &[("train", 402, 16, "1.13 GiB"), ("val", 48, 2, "138.06 MiB")]),
    p("qut_dexterous_manpulation", "0.1.0", &[("train", 200, 105, "35.00 GiB")]),
    p("robo_net", "0.1.0", &[("train", 82775, 1024, "218.71 GiB")]),
    p("robo_set", "0.0.1", &[("train", 18250, 1024, "178.65 GiB")]),
    p("robot_vqa", "0.1.0", &[("test", 3774, 16, "1.55 GiB"), ("train", 3331523, 2048, "1.29 TiB")]),
    p("roboturk", "0.1.0", &[("test", 199, 60, "4.66 GiB"), ("train", 1796, 494, "40.73 GiB")]),
    p("spoc", "0.0.1", &[("train", 212043, 1024, "697.31 GiB"), ("val", 21108, 1024, "68.36 GiB")]),
    p("stanford_hydra_dataset_converted_externally_to_rlds", "0.1.0", &[("train", 570, 350, "72.48 GiB")]),
    p("stanford_kuka_multimodal_dataset_converted_externally_to_rlds", "0.1.0", &[("train", 3000, 256, "31.98 GiB")]),
    p("stanford_mask_vit_converted_externally_to_rlds", "0.1.0", &[("train", 9109, 1023, "75.41 GiB"), ("val", 91, 8, "770.63 MiB")]),
    p("stanford_robocook_converted_externally_to_rlds", "0.1.0", &[("train", 2460, 923, "124.62 GiB")]),
    p("taco_play", "0.1.0", &[("test", 361, 64, "4.79 GiB"), ("train", 3242, 511, "42.98 GiB")]),
    p("tidybot", "0.0.1", &[("train", 24, 1, "20.10 MiB")]),
    p("tokyo_u_lsmo_converted_externally_to_rlds", "0.1.0", &[("train", 50, 4, "335.71 MiB")]),
    p("toto", "0.1.0", &[("test", 101, 52, "12.24 GiB"), ("train", 902, 415, "115.42 GiB")]),
    p("ucsd_kitchen_dataset_converted_externally_to_rlds", "0.1.0", &[("train", 150, 16, "1.33 GiB")]),
    p("ucsd_pick_and_place_dataset_converted_externally_to_rlds", "0.1.0", &[("train", 1355, 32, "3.53 GiB")]),
    p("uiuc_d3field", "0.1.0", &[("train", 192, 98, "15.82 GiB")]),
    p("usc_cloth_sim_converted_externally_to_rlds", "0.1.0", &[("train", 800, 2, "203.61 MiB"), ("val", 200, 1, "50.90 MiB")]),
    p("utaustin_mutex", "0.1.0", &[("train", 1500, 256, "20.79 GiB")]),
    p("utokyo_pr2_opening_fridge_converted_externally_to_rlds", "0.1.0", &[("train", 64, 4, "286.12 MiB"), ("val", 16, 1, "74.46 MiB")]),
    p("utokyo_pr2_tabletop_manipulation_converted_externally_to_rlds", "0.1.0", &[("train", 192, 8, "668.53 MiB"), ("val", 48, 2, "160.84 MiB")]),
    p("utokyo_saytap_converted_externally_to_rlds", "0.1.0", &[("train", 20, 1, "55.34 MiB")]),
    p("utokyo_xarm_bimanual_converted_externally_to_rlds", "0.1.0", &[("train", 64, 1, "126.89 MiB"), ("val", 6, 1, "11.55 MiB")]),
    p("utokyo_xarm_pick_and_place_converted_externally_to_rlds", "0.1.0", &[("train", 92, 16, "1.17 GiB"), ("val", 10, 1, "122.30 MiB")]),
    p("vima_converted_externally_to_rlds", "0.0.1", &[("train", 660103, 2048, "1.39 TiB")]),
    p("viola", "0.1.0", &[("test", 15, 7, "1.01 GiB"), ("train", 135, 81, "9.39 GiB")]),
];

impl Published {
    /// Episodes in all splits.
    pub fn episodes(&self) -> u64 {
        self.splits.iter().map(|s| s.1).sum()
    }

    /// Bytes in all splits (from the published sizes, so to their three digits).
    pub fn bytes(&self) -> u64 {
        self.splits.iter().filter_map(|s| size_bytes(s.3)).sum()
    }

    /// The figures as JSON, for `datasets --json`.
    pub fn to_json(&self) -> serde_json::Value {
        let splits: Vec<_> = self
            .splits
            .iter()
            .map(|&(split, episodes, shards, size)| {
                serde_json::json!({"split": split, "episodes": episodes, "shards": shards, "size": size, "bytes": size_bytes(size)})
            })
            .collect();
        serde_json::json!({"version": self.version, "episodes": self.episodes(), "bytes": self.bytes(), "splits": splits, "source": self.source})
    }
}

/// "340.85 GiB" (TFDS's binary units) or "110.2 GB" (decimal) → bytes.
pub fn size_bytes(size: &str) -> Option<u64> {
    let (n, unit) = size.split_once(' ')?;
    let n: f64 = n.parse().ok()?;
    let scale = match unit {
        "MB" => 1_000_000,
        "GB" => 1_000_000_000,
        "KiB" => 1u64 << 10,
        "MiB" => 1 << 20,
        "GiB" => 1 << 30,
        "TiB" => 1 << 40,
        _ => return None,
    };
    Some((n * scale as f64).round() as u64)
}

/// Where the robot of each dataset comes from: the `robot_type` of every dataset in
/// rcdotson/openx2lerobot `openx2lerobot/oxe_utils/configs.py`, which adds the OXE dataset
/// spreadsheet's robot column to OpenVLA's OXE configs (its `fmb_dataset` and `roboset`
/// are the bucket's `fmb` and `robo_set`).
pub const ROBOT_SOURCE: &str = "robot_type in rcdotson/openx2lerobot openx2lerobot/oxe_utils/configs.py (OpenVLA's OXE configs with the OXE spreadsheet's robot)";

/// Each dataset's robot (masses, where a source has one, are in [`ROBOT_MASSES`]).
#[rustfmt::skip]
const ROBOTS: &[(&str, &str)] = &[
    ("fractal20220817_data", "Google Robot"),
    ("kuka", "Kuka iiwa"),
    ("bridge", "WidowX"),
    ("bridge_orig", "WidowX"),
    ("bridge_dataset", "WidowX"),
    ("taco_play", "Franka"),
    ("jaco_play", "Jaco 2"),
    ("berkeley_cable_routing", "Franka"),
    ("roboturk", "Sawyer"),
    ("nyu_door_opening_surprising_effectiveness", "Hello Stretch"),
    ("viola", "Franka"),
    ("berkeley_autolab_ur5", "UR5"),
    ("toto", "Franka"),
    ("language_table", "xArm"),
    ("columbia_cairlab_pusht_real", "UR5"),
    ("stanford_kuka_multimodal_dataset_converted_externally_to_rlds", "Kuka iiwa"),
    ("nyu_rot_dataset_converted_externally_to_rlds", "xArm"),
    ("stanford_hydra_dataset_converted_externally_to_rlds", "Franka"),
    ("austin_buds_dataset_converted_externally_to_rlds", "Franka"),
    ("nyu_franka_play_dataset_converted_externally_to_rlds", "Franka"),
    ("maniskill_dataset_converted_externally_to_rlds", "Franka"),
    ("furniture_bench_dataset_converted_externally_to_rlds", "Franka"),
    ("cmu_franka_exploration_dataset_converted_externally_to_rlds", "Franka"),
    ("ucsd_kitchen_dataset_converted_externally_to_rlds", "xArm"),
    ("ucsd_pick_and_place_dataset_converted_externally_to_rlds", "xArm"),
    ("austin_sailor_dataset_converted_externally_to_rlds", "Franka"),
    ("austin_sirius_dataset_converted_externally_to_rlds", "Franka"),
    ("bc_z", "Google Robot"),
    ("utokyo_pr2_opening_fridge_converted_externally_to_rlds", "PR2"),
    ("utokyo_pr2_tabletop_manipulation_converted_externally_to_rlds", "PR2"),
    ("utokyo_xarm_pick_and_place_converted_externally_to_rlds", "xArm"),
    ("utokyo_xarm_bimanual_converted_externally_to_rlds", "xArm Bimanual"),
    ("robo_net", "Multi-Robot"),
    ("berkeley_mvp_converted_externally_to_rlds", "xArm"),
    ("berkeley_rpt_converted_externally_to_rlds", "Franka"),
    ("kaist_nonprehensile_converted_externally_to_rlds", "Franka"),
    ("stanford_mask_vit_converted_externally_to_rlds", "Sawyer"),
    ("tokyo_u_lsmo_converted_externally_to_rlds", "Cobotta"),
    ("dlr_sara_pour_converted_externally_to_rlds", "DLR SARA"),
    ("dlr_sara_grid_clamp_converted_externally_to_rlds", "DLR SARA"),
    ("dlr_edan_shared_control_converted_externally_to_rlds", "DLR EDAN"),
    ("asu_table_top_converted_externally_to_rlds", "UR5"),
    ("stanford_robocook_converted_externally_to_rlds", "Franka"),
    ("imperialcollege_sawyer_wrist_cam", "Sawyer"),
    ("iamlab_cmu_pickup_insert_converted_externally_to_rlds", "Franka"),
    ("uiuc_d3field", "Kinova Gen3"),
    ("utaustin_mutex", "Franka"),
    ("berkeley_fanuc_manipulation", "Fanuc Mate"),
    ("cmu_playing_with_food", "Franka"),
    ("cmu_play_fusion", "Franka"),
    ("cmu_stretch", "Hello Stretch"),
    ("berkeley_gnm_recon", "Jackal"),
    ("berkeley_gnm_cory_hall", "RC Car"),
    ("berkeley_gnm_sac_son", "TurtleBot 2"),
    ("droid", "Franka"),
    ("fmb", "Franka"),
    ("dobbe", "Hello Stretch"),
    ("robo_set", "Franka"),
];

/// A robot's mass: the sum of the link masses in a published description of the robot
/// (the manufacturer's URDF or a model derived from it), because no datasheet figure
/// could be cited for most of them. Datasheets differ by a few kg (other builds, cables,
/// flanges); `covers` says which model and parts the sum is of.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct RobotMass {
    pub robot: &'static str,
    pub kg: f64,
    pub covers: &'static str,
    pub source: &'static str,
}

/// Masses for the robots of [`ROBOTS`] that have a description with link masses. Not
/// recorded: Google Robot (its MuJoCo model gives the arm's link masses but none for the
/// mobile base), PR2, Cobotta, DLR SARA and EDAN, Fanuc Mate, xArm Bimanual,
/// the mobile bases and Multi-Robot (several robots).
#[rustfmt::skip]
const ROBOT_MASSES: &[RobotMass] = &[
    RobotMass { robot: "WidowX", kg: 2.13, covers: "WidowX 250 6DOF (wx250s) with its gripper, the arm of BridgeData V2", source: "google-deepmind/mujoco_menagerie trossen_wx250s/wx250s.xml @3ff28577 (Trossen's URDF), sum of body masses" },
    RobotMass { robot: "Jaco 2", kg: 4.03, covers: "Jaco 2 6-DoF (j2n6s300) with its three-finger hand (the sources name only \"Jaco 2\")", source: "Kinovarobotics/kinova-ros kinova_description/urdf/kinova_inertial.xacro @0296c917 with j2n6s300.xacro, sum of link masses" },
    RobotMass { robot: "Kinova Gen3", kg: 8.19, covers: "7-DoF arm with the bracelet, no gripper", source: "google-deepmind/mujoco_menagerie kinova_gen3/gen3.xml @39664247 (Kinova's URDF), sum of body masses" },
    RobotMass { robot: "xArm", kg: 12.07, covers: "xArm7 with its gripper (the sources name only \"xArm\"; UFactory's sheet gives 11.2 / 12.2 / 13.7 kg for the xArm 5 / 6 / 7 arm alone, westonrobot/docs robot/manipulator/xarm.md)", source: "google-deepmind/mujoco_menagerie ufactory_xarm7/xarm7.xml @4f04d622, sum of body masses" },
    RobotMass { robot: "Franka", kg: 17.45, covers: "Panda arm with the Franka hand", source: "google-deepmind/mujoco_menagerie franka_emika_panda/panda.xml @1b428b08 (franka_ros), sum of body masses" },
    RobotMass { robot: "Sawyer", kg: 20.73, covers: "arm with its head, no gripper", source: "google-deepmind/mujoco_menagerie rethink_robotics_sawyer/sawyer.xml @28ffb48b (Rethink's URDF), sum of body masses" },
    RobotMass { robot: "UR5", kg: 20.99, covers: "arm with its base, no gripper (the base's 4.0 kg is marked \"might be incorrect\" in the file)", source: "ros-industrial/universal_robot ur_description/urdf/ur5.urdf.xacro @017ca5ce (link masses from urcontrol.conf), sum of link masses" },
    RobotMass { robot: "Hello Stretch", kg: 22.79, covers: "the whole robot: mobile base, mast, telescoping arm, gripper", source: "google-deepmind/mujoco_menagerie hello_robot_stretch/stretch.xml @163a7e30 (Hello Robot's URDF), sum of geom masses" },
    RobotMass { robot: "Kuka iiwa", kg: 30.61, covers: "LBR iiwa 14 R820 arm, no gripper (the sources name only \"Kuka iiwa\"; the iiwa 7 R800 is lighter)", source: "google-deepmind/mujoco_menagerie kuka_iiwa_14/iiwa14.xml @28ffb48b, sum of body masses" },
];

/// A robot's mass with its source, for robots of [`ROBOTS`] that have one.
pub fn robot_mass(robot: &str) -> Option<&'static RobotMass> {
    ROBOT_MASSES.iter().find(|m| m.robot == robot)
}

/// The robot a dataset was recorded with, when the source names one.
pub fn robot(name: &str) -> Option<&'static str> {
    ROBOTS.iter().find(|r| r.0 == name).map(|r| r.1)
}

/// Datasets the OXE bucket does not hold, with where their builds are published (a
/// folder of `NAME/VERSION` builds, read over plain HTTPS) and the source that says so.
const ELSEWHERE: &[(&str, &str, &str)] = &[(
    "bridge_dataset",
    "https://rail.eecs.berkeley.edu/datasets/bridge_release/data/tfds",
    "Octo's oxe_standardization_transforms.py (\"not actually the official OXE copy of bridge, it is our own more up-to-date copy\") and OpenVLA's README (wget of bridge_dataset/)",
)];

/// Where a dataset outside the OXE bucket is published, and the source: `None` for the
/// bucket's own.
pub fn published_elsewhere(name: &str) -> Option<(&'static str, &'static str)> {
    ELSEWHERE.iter().find(|e| e.0 == name).map(|e| (e.1, e.2))
}

/// Every build with published figures, in table order.
pub fn published_builds() -> &'static [Published] {
    PUBLISHED
}

/// The published figures of a dataset's build.
pub fn published(name: &str) -> Option<&'static Published> {
    PUBLISHED.iter().find(|p| p.name == name)
}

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

/// Where the registry's rate for `name` comes from, in full (docs/registry.md).
pub fn rate_source(name: &str) -> Option<&'static str> {
    ENTRIES.iter().find(|e| e.name == name).map(|e| e.hz_source)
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
            assert!(!e.versions.is_empty(), "{}: no version", e.name);
            for v in e.versions {
                assert_eq!(v.split('.').count(), 3, "{}: version {v}", e.name);
            }
        }
        assert_eq!(
            entry("droid").unwrap().cameras[0],
            "observation/exterior_image_1_left"
        );
        assert!(entry("dobbe").unwrap().hz_source.contains("30 Hz"));
        assert!(entry("utokyo_saytap_converted_externally_to_rlds")
            .unwrap()
            .hz_source
            .contains("50 Hz"));
        assert_eq!(entry("spoc").unwrap().hz, "10");
        // Every published build has a rate or a reason it has none, and the two exclude.
        for p in PUBLISHED {
            assert!(
                entry(p.name).is_some() != no_rate(p.name).is_some(),
                "{}",
                p.name
            );
        }
    }

    #[test]
    fn every_published_figure_parses() {
        let mut names: Vec<_> = PUBLISHED.iter().map(|p| p.name).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), PUBLISHED.len());
        for p in PUBLISHED {
            assert_eq!(p.version.split('.').count(), 3, "{}", p.name);
            for s in p.splits {
                assert!(s.1 > 0 && s.2 > 0, "{}", p.name);
                assert!(
                    size_bytes(s.3).is_some_and(|b| b > 0),
                    "{}: {}",
                    p.name,
                    s.3
                );
            }
            // A published build of a dataset the registry knows is at a version it names.
            if let Some(e) = entry(p.name) {
                assert!(e.versions.contains(&p.version), "{}: {}", p.name, p.version);
            }
        }
        let fractal = published("fractal20220817_data").unwrap();
        assert_eq!((fractal.episodes(), fractal.splits[0].2), (87212, 1024));
        assert_eq!(size_bytes("1.70 TiB"), Some(1_869_169_767_219));
        assert_eq!(published("bridge").unwrap().episodes(), 3475 + 25460);
        assert!(published("bridge").unwrap().from_dataset_info());
    }

    #[test]
    fn bridge_figures_add_up_to_their_sources() {
        for name in ["bridge_dataset", "bridge_orig"] {
            let b = published(name).unwrap();
            assert!(!b.from_dataset_info(), "{name}");
            // OpenVLA's count of every split, and its README's size of the whole build.
            assert_eq!(b.episodes(), 60064);
            assert_eq!(b.bytes(), 124_000_000_000);
            let shards: Vec<_> = b.splits.iter().map(|s| (s.0, s.2)).collect();
            assert_eq!(shards, [("train", 1024), ("val", 128)]);
            // The bytes are divided by shard count, to the published three digits.
            let train = size_bytes(b.splits[0].3).unwrap() as f64;
            assert!((train / 124e9 - 1024.0 / 1152.0).abs() < 1e-3, "{train}");
            for figure in ["53192", "60064", "124 GB", "-of-01024", "-of-00128"] {
                assert!(b.source.contains(figure), "{figure}");
            }
            assert_eq!(b.to_json()["source"], BRIDGE_SOURCE);
        }
    }

    #[test]
    fn robots_name_known_datasets_once() {
        let mut names: Vec<_> = ROBOTS.iter().map(|r| r.0).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), ROBOTS.len());
        for (d, r) in ROBOTS {
            assert!(
                entry(d).is_some() || published(d).is_some(),
                "{d} is not a dataset of the release"
            );
            assert!(!r.is_empty());
        }
        for m in ROBOT_MASSES {
            assert!(
                ROBOTS.iter().any(|r| r.1 == m.robot),
                "{} names no robot of the table",
                m.robot
            );
            assert!(m.kg > 1.0 && m.kg < 300.0 && !m.source.is_empty() && !m.covers.is_empty());
        }
        assert_eq!(robot_mass("WidowX").map(|m| m.kg), Some(2.13));
        assert!(robot_mass("Google Robot").is_none());
        assert_eq!(robot("droid"), Some("Franka"));
        assert_eq!(robot("bridge_dataset"), Some("WidowX"));
        assert_eq!(robot("not_a_dataset"), None);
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
