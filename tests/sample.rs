use openx_sound::model::Values;
use openx_sound::source::tfds::{self, Build};
use serde_json::Value;

use crate::util;

#[test]
fn regenerating_the_sample_gives_identical_bytes() {
    let tmp = tempfile::tempdir().unwrap();
    openx_sound::sample::write(tmp.path()).unwrap();
    let shipped = util::repo().join("sample/oxs_tabletop");
    let fresh = tmp.path().join("oxs_tabletop");
    let mut files: Vec<_> = std::fs::read_dir(shipped.join("1.0.0"))
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    files.sort();
    assert_eq!(files.len(), 5);
    for f in &files {
        let a = std::fs::read(shipped.join("1.0.0").join(f)).unwrap();
        let b = std::fs::read(fresh.join("1.0.0").join(f)).unwrap();
        assert!(
            a == b,
            "{f:?} differs from a fresh `openx-sound make-sample`"
        );
    }
    assert_eq!(
        std::fs::read(shipped.join("events.json")).unwrap(),
        std::fs::read(fresh.join("events.json")).unwrap()
    );
}

#[test]
fn sample_events_match_what_the_frames_show() {
    let events: Value = serde_json::from_slice(
        &std::fs::read(util::repo().join("sample/oxs_tabletop/events.json")).unwrap(),
    )
    .unwrap();
    let build = Build::open(&util::sample_build()).unwrap();
    let (episodes, skipped) = tfds::read_all(&build, &[]).unwrap();
    assert!(skipped.is_empty());
    assert_eq!(episodes.len(), events["episodes"].as_array().unwrap().len());
    for e in events["episodes"].as_array().unwrap() {
        let ep = episodes
            .iter()
            .find(|x| x.identity == e["identity"].as_str().unwrap())
            .unwrap();
        assert_eq!(ep.num_steps as u64, e["num_steps"].as_u64().unwrap());
        let state = ep.step("observation/state").unwrap();
        for ev in e["events"].as_array().unwrap() {
            let step = ev["step"].as_u64().unwrap() as usize;
            let block = ev["block"].as_u64().unwrap() as usize;
            let s = state.f32_step(step).unwrap();
            let prev = state.f32_step(step - 1).unwrap();
            // State: [gx, gz, open, b0x, b0y, b1x, b1y, holding]; y of the table is 100/128.
            let (y, prev_y) = (s[4 + 2 * block], prev[4 + 2 * block]);
            match ev["type"].as_str().unwrap() {
                "impact" | "bounce_impact" => {
                    assert_eq!(
                        y,
                        100.0 / 128.0,
                        "block rests on the table at the impact frame"
                    );
                    assert!(prev_y < y, "and was above it the frame before");
                }
                "release" => assert_eq!((prev[7], s[7]), (1.0, 0.0)),
                // Finger tips reach the top of the resting block (2 px above its base) and stop descending.
                "grasp_contact" => {
                    assert_eq!(s[1], 98.0 / 128.0, "gripper at the block");
                    assert!(prev[1] < s[1], "and was still descending");
                }
                other => panic!("unknown event {other}"),
            }
        }
        assert!(
            matches!(ep.step("is_first").unwrap().values, Values::I64(ref v) if v[0] == 1 && v[1..].iter().all(|&x| x == 0))
        );
    }
}
