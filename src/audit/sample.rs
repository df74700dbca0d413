//! The audit sample: which episodes are audited, which carry a hidden control, and the
//! order each annotator sees them in. A pure function of the dataset's episode list, the
//! seed and the options, so the same inputs always give the same audit.
//!
//! Every episode gets a key, sha256(seed, dataset, identity); each source dataset gets a
//! share of the sample in proportion to its episodes (largest remainders, capped by
//! `--per-dataset`, the rest handed to datasets with episodes to spare) and takes its
//! smallest keys. A key depends on nothing but the episode, so adding episodes to one
//! dataset does not reshuffle another's.

use std::collections::BTreeMap;

use sha2::{Digest, Sha256};

/// One episode the sample can draw.
#[derive(Debug, Clone)]
pub struct Candidate {
    pub episode_index: u64,
    pub dataset: String,
    pub identity: String,
    /// The sync check called it out of sync.
    pub flagged: bool,
}

/// Why an item is in the audit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Selected {
    /// The stratified random sample: what the headline figure is computed on.
    Stratified,
    /// Added because the sync check flagged it (`--include-flagged`).
    Flagged,
    /// A hidden control (its track shifted or swapped).
    Control,
}

/// What a control does to its episode's track.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Control {
    /// The track delayed (positive) or advanced by this many milliseconds, circularly (the
    /// track's own sound fills the gap), same length.
    Shift { shift_ms: i64 },
    /// Another episode's track, cut or repeated to this one's length.
    Swap { donor_episode: u64 },
}

/// One thing an annotator judges.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Item {
    /// Opaque: says nothing of the episode or of being a control.
    pub item_id: String,
    pub episode_index: u64,
    pub dataset: String,
    pub identity: String,
    pub selected: Selected,
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub control: Option<Control>,
}

/// Options that shape the sample.
#[derive(Debug, Clone)]
pub struct SampleOptions {
    pub size: usize,
    pub seed: u64,
    pub per_dataset: Option<usize>,
    pub include_flagged: bool,
    pub controls: usize,
    pub annotators: usize,
}

/// The drawn audit: items in audit order, and each annotator's order of item ids.
#[derive(Debug, Clone)]
pub struct Drawn {
    pub items: Vec<Item>,
    pub orders: Vec<Vec<String>>,
    /// Per dataset: (episodes available, drawn by stratification).
    pub strata: BTreeMap<String, (usize, usize)>,
}

fn digest(parts: &[&[u8]]) -> [u8; 32] {
    let mut h = Sha256::new();
    for p in parts {
        h.update((p.len() as u64).to_le_bytes());
        h.update(p);
    }
    h.finalize().into()
}

// Identities are not always unique within a dataset (real Bridge debug episodes repeat
// theirs across splits), so the episode index is part of every digest.
fn key(seed: u64, c: &Candidate) -> [u8; 32] {
    digest(&[
        b"audit-key",
        &seed.to_le_bytes(),
        c.dataset.as_bytes(),
        c.identity.as_bytes(),
        &c.episode_index.to_le_bytes(),
    ])
}

/// A deterministic stream of numbers for one purpose of one seed.
fn stream(seed: u64, purpose: &str, i: u64) -> u64 {
    let d = digest(&[
        b"audit-stream",
        &seed.to_le_bytes(),
        purpose.as_bytes(),
        &i.to_le_bytes(),
    ]);
    u64::from_le_bytes(d[..8].try_into().unwrap_or([0; 8]))
}

fn item_id(seed: u64, c: &Candidate, role: &str) -> String {
    let d = digest(&[
        b"audit-item",
        &seed.to_le_bytes(),
        c.dataset.as_bytes(),
        c.identity.as_bytes(),
        &c.episode_index.to_le_bytes(),
        role.as_bytes(),
    ]);
    format!("i{}", hex::encode(&d[..6]))
}

/// Sample sizes per dataset: proportional (largest remainders), capped, redistributed.
fn quotas(
    sizes: &BTreeMap<String, usize>,
    n: usize,
    cap: Option<usize>,
) -> BTreeMap<String, usize> {
    let limit = |d: &str| sizes[d].min(cap.unwrap_or(usize::MAX));
    let mut q: BTreeMap<String, usize> = sizes.keys().map(|d| (d.clone(), 0)).collect();
    let mut left = n.min(sizes.keys().map(|d| limit(d)).sum());
    // Each round hands out what is left in proportion among the datasets with room; a round
    // that hands out nothing by floors gives one each by largest remainder.
    while left > 0 {
        let open: Vec<&String> = sizes.keys().filter(|d| q[*d] < limit(d)).collect();
        let weight: usize = open.iter().map(|d| sizes[*d]).sum();
        if open.is_empty() || weight == 0 {
            break;
        }
        let mut given = 0;
        let mut rema: Vec<(u128, &String)> = Vec::new();
        for d in &open {
            let exact = left as u128 * sizes[*d] as u128;
            let share = (exact / weight as u128) as usize;
            let room = limit(d) - q[*d];
            let take = share.min(room);
            *q.get_mut(*d).unwrap_or(&mut 0) += take;
            given += take;
            if take < room {
                rema.push((exact % weight as u128, d));
            }
        }
        left -= given;
        // Largest remainder first; ties by name.
        rema.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(b.1)));
        for (_, d) in rema {
            if left == 0 {
                break;
            }
            if q[d] < limit(d) {
                *q.get_mut(d).unwrap_or(&mut 0) += 1;
                left -= 1;
            }
        }
    }
    q
}

/// Draws the audit from `candidates` (every written episode).
pub fn draw(candidates: &[Candidate], o: &SampleOptions) -> Drawn {
    let mut by_dataset: BTreeMap<String, Vec<(&Candidate, [u8; 32])>> = BTreeMap::new();
    for c in candidates {
        by_dataset
            .entry(c.dataset.clone())
            .or_default()
            .push((c, key(o.seed, c)));
    }
    for v in by_dataset.values_mut() {
        v.sort_by_key(|a| a.1);
    }
    let sizes: BTreeMap<String, usize> = by_dataset
        .iter()
        .map(|(d, v)| (d.clone(), v.len()))
        .collect();
    let q = quotas(&sizes, o.size, o.per_dataset);
    let mut chosen: Vec<(&Candidate, [u8; 32], Selected)> = Vec::new();
    let mut strata = BTreeMap::new();
    let mut spare: Vec<(&Candidate, [u8; 32])> = Vec::new();
    for (d, v) in &by_dataset {
        let k = q.get(d).copied().unwrap_or(0);
        strata.insert(d.clone(), (v.len(), k));
        for (i, (c, key)) in v.iter().enumerate() {
            if i < k {
                chosen.push((c, *key, Selected::Stratified));
            } else {
                spare.push((c, *key));
            }
        }
    }
    if o.include_flagged {
        // Every flagged episode the stratified draw left out.
        let (flagged, rest): (Vec<_>, Vec<_>) = spare.into_iter().partition(|(c, _)| c.flagged);
        chosen.extend(flagged.into_iter().map(|(c, k)| (c, k, Selected::Flagged)));
        spare = rest;
    }
    // Audit order: by key, so datasets interleave at random.
    chosen.sort_by_key(|a| a.1);
    spare.sort_by_key(|a| a.1);
    let mut items: Vec<Item> = chosen
        .iter()
        .map(|(c, _, sel)| Item {
            item_id: item_id(o.seed, c, "episode"),
            episode_index: c.episode_index,
            dataset: c.dataset.clone(),
            identity: c.identity.clone(),
            selected: *sel,
            control: None,
        })
        .collect();
    items.extend(controls(o, &chosen, &spare, candidates));
    let orders = (0..o.annotators)
        .map(|a| {
            let mut ids: Vec<(u64, String)> = items
                .iter()
                .enumerate()
                .map(|(i, it)| {
                    (
                        stream(o.seed, &format!("order-{a}"), i as u64),
                        it.item_id.clone(),
                    )
                })
                .collect();
            ids.sort();
            ids.into_iter().map(|(_, id)| id).collect()
        })
        .collect();
    Drawn {
        items,
        orders,
        strata,
    }
}

/// Hidden controls: episodes outside the sample where there are enough (so no video is
/// seen twice), else sampled ones again; three in four shifted by 300 to 600 ms either way,
/// the rest given another episode's track.
fn controls(
    o: &SampleOptions,
    chosen: &[(&Candidate, [u8; 32], Selected)],
    spare: &[(&Candidate, [u8; 32])],
    all: &[Candidate],
) -> Vec<Item> {
    let bases: Vec<&Candidate> = spare
        .iter()
        .map(|(c, _)| *c)
        .chain(chosen.iter().map(|(c, _, _)| *c))
        .take(o.controls)
        .collect();
    bases
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let r = stream(o.seed, "control", i as u64);
            let donor = all
                .iter()
                .filter(|d| d.episode_index != c.episode_index)
                .nth((r >> 8) as usize % all.len().saturating_sub(1).max(1));
            let control = match donor {
                Some(d) if r % 4 == 3 => Control::Swap {
                    donor_episode: d.episode_index,
                },
                _ => {
                    let magnitude = 300 + (r >> 16) % 301;
                    let sign = if (r >> 40) & 1 == 0 { 1 } else { -1 };
                    Control::Shift {
                        shift_ms: sign * magnitude as i64,
                    }
                }
            };
            Item {
                item_id: item_id(o.seed, c, &format!("control-{i}")),
                episode_index: c.episode_index,
                dataset: c.dataset.clone(),
                identity: c.identity.clone(),
                selected: Selected::Control,
                control: Some(control),
            }
        })
        .collect()
}

/// The track a control's preview carries, exactly `len` samples.
pub fn control_track(own: &[f32], donor: Option<&[f32]>, control: &Control) -> Vec<f32> {
    let len = own.len();
    match control {
        // Circular: the track's own sound fills what the shift uncovers, so a control differs
        // from its twin in timing only, never by a silent end.
        Control::Shift { shift_ms } => crate::transform::synccheck::shifted(own, *shift_ms),
        Control::Swap { .. } => {
            // A shorter donor repeats: a silent end would tell the swap apart.
            match donor.filter(|d| !d.is_empty()) {
                Some(src) => (0..len).map(|n| src[n % src.len()]).collect(),
                None => vec![0.0; len],
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cands(spec: &[(&str, usize)]) -> Vec<Candidate> {
        let mut out = Vec::new();
        let mut i = 0;
        for (d, n) in spec {
            for k in 0..*n {
                out.push(Candidate {
                    episode_index: i,
                    dataset: d.to_string(),
                    identity: format!("{d}/{k}"),
                    flagged: k % 10 == 0,
                });
                i += 1;
            }
        }
        out
    }

    fn opts(size: usize) -> SampleOptions {
        SampleOptions {
            size,
            seed: 7,
            per_dataset: None,
            include_flagged: false,
            controls: 0,
            annotators: 2,
        }
    }

    #[test]
    fn strata_are_proportional_capped_and_redistributed() {
        let c = cands(&[("a", 600), ("b", 300), ("c", 100)]);
        let d = draw(&c, &opts(100));
        assert_eq!(d.strata["a"], (600, 60));
        assert_eq!(d.strata["b"], (300, 30));
        assert_eq!(d.strata["c"], (100, 10));
        // Remainders: 7 of 3 datasets of 1/3 each.
        let c3 = cands(&[("a", 10), ("b", 10), ("c", 10)]);
        let d = draw(&c3, &opts(7));
        let got: Vec<usize> = d.strata.values().map(|s| s.1).collect();
        assert_eq!(got.iter().sum::<usize>(), 7);
        assert!(got.iter().all(|&k| k == 2 || k == 3), "{got:?}");
        // A cap moves the excess to the others.
        let d = draw(
            &c,
            &SampleOptions {
                per_dataset: Some(40),
                ..opts(100)
            },
        );
        assert_eq!(d.strata["a"].1, 40);
        assert_eq!(d.strata["b"].1 + d.strata["c"].1, 60);
        assert!(d.strata["b"].1 <= 40 && d.strata["c"].1 <= 40);
        // Asking for more than there is: everything.
        let d = draw(&c3, &opts(500));
        assert_eq!(d.items.len(), 30);
    }

    #[test]
    fn same_seed_same_audit_other_seed_other_episodes() {
        let c = cands(&[("a", 200), ("b", 50)]);
        let o = SampleOptions {
            controls: 5,
            ..opts(40)
        };
        let (x, y) = (draw(&c, &o), draw(&c, &o));
        let ids = |d: &Drawn| {
            d.items
                .iter()
                .map(|i| i.item_id.clone())
                .collect::<Vec<_>>()
        };
        assert_eq!(ids(&x), ids(&y));
        assert_eq!(x.orders, y.orders);
        assert_ne!(x.orders[0], x.orders[1], "annotators share an order");
        let z = draw(
            &c,
            &SampleOptions {
                seed: 8,
                ..o.clone()
            },
        );
        assert_ne!(ids(&x), ids(&z));
        // Controls: hidden among the rest, with their own ids, each with a control.
        let ctl: Vec<&Item> = x
            .items
            .iter()
            .filter(|i| i.selected == Selected::Control)
            .collect();
        assert_eq!(ctl.len(), 5);
        assert!(ctl.iter().all(|i| i.control.is_some()));
        let mut all = ids(&x);
        all.sort();
        all.dedup();
        assert_eq!(all.len(), x.items.len(), "item ids collide");
    }

    #[test]
    fn include_flagged_adds_the_flagged_episodes_the_draw_left_out() {
        let c = cands(&[("a", 100)]);
        let d = draw(
            &c,
            &SampleOptions {
                include_flagged: true,
                ..opts(10)
            },
        );
        let flagged_total = c.iter().filter(|c| c.flagged).count();
        let stratified_flagged = d
            .items
            .iter()
            .filter(|i| i.selected == Selected::Stratified && c[i.episode_index as usize].flagged)
            .count();
        let added = d
            .items
            .iter()
            .filter(|i| i.selected == Selected::Flagged)
            .count();
        assert_eq!(stratified_flagged + added, flagged_total);
        assert_eq!(d.items.len(), 10 + added);
    }

    #[test]
    fn a_shift_moves_the_track_and_keeps_its_length() {
        let own: Vec<f32> = (0..32000).map(|i| i as f32).collect();
        let later = control_track(&own, None, &Control::Shift { shift_ms: 500 });
        assert_eq!(later.len(), own.len());
        assert_eq!(later[8000], 0.0);
        assert_eq!(later[8100], 100.0);
        // What the shift uncovers is the track's own sound, never silence.
        assert_eq!(later[0], 24000.0);
        let earlier = control_track(&own, None, &Control::Shift { shift_ms: -500 });
        assert_eq!(earlier[0], 8000.0);
        assert_eq!(earlier[23900], 31900.0);
        assert_eq!(earlier[31999], 7999.0);
        // A shorter donor repeats rather than leaving the end silent.
        let donor: Vec<f32> = (1..=100).map(|i| i as f32).collect();
        let swapped = control_track(&own, Some(&donor), &Control::Swap { donor_episode: 1 });
        assert_eq!(
            (swapped.len(), swapped[99], swapped[100], swapped[31999]),
            (32000, 100.0, 1.0, 100.0)
        );
    }
}
