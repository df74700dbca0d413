//! report.html: the page's sections (statistics, inputs, per-dataset counts, skips, audio,
//! the sync check, runs and model work), every text escaped, plots inline.

use std::fmt::Write as _;

use crate::sink::dataset::EpisodeAudio;

use super::plots::{self, esc};
use super::{audio_columns, conclusive_offsets, ModelWork, Report, RunFigures, SyncSummary};

/// The Inputs table's rows on the model: which one, its code, licences and checkpoints.
fn model_rows(h: &mut String, m: &crate::sink::dataset::ModelProvenance) {
    let model = if m.model.is_empty() {
        "(the pack names none)".to_string()
    } else {
        m.model.clone()
    };
    let _ = write!(h, "<tr><td>model</td><td>{}", esc(&model));
    if !m.code.is_empty() {
        let _ = write!(h, " &middot; code {}", esc(&m.code));
    }
    h.push_str("</td></tr>");
    for (what, licence) in &m.license {
        let _ = write!(
            h,
            "<tr><td>licence ({})</td><td>{}</td></tr>",
            esc(what),
            esc(licence)
        );
    }
    for (role, sha) in &m.checkpoints {
        let _ = write!(
            h,
            "<tr><td>checkpoint {}</td><td><code>{}</code></td></tr>",
            esc(role),
            esc(sha)
        );
    }
}

/// report.html: inputs, per-dataset counts, skips, audio histograms, the sync check, runs.
pub(super) fn render_html(report: &Report, audio: &[(String, EpisodeAudio)]) -> String {
    let [dur, rms, peak, clip, silent] = audio_columns(audio);
    let mut h = String::new();
    let d = &report.dataset;
    let _ = write!(h, "<!doctype html><html><head><meta charset=\"utf-8\"><title>OpenX-Sound build report</title><style>body{{font-family:sans-serif;max-width:980px;margin:2em auto;color:#222}}table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:3px 8px;text-align:right}}th{{background:#f3f3f3}}td:first-child{{text-align:left}}.plots svg{{margin:4px;border:1px solid #ddd}}code{{font-size:12px}}</style></head><body>");
    let _ = write!(
        h,
        "<h1>OpenX-Sound build report</h1><p>{} &middot; schema {} &middot; {} Hz audio</p>",
        esc(&d.tool),
        esc(&d.schema_version),
        d.sample_rate
    );
    if let Some(n) = d.model.notice() {
        let _ = write!(
            h,
            "<p class=\"notice\" style=\"background:#fff3cd;border:1px solid #e0c060;padding:.6em\"><b>{}</b> {}</p>",
            if d.model.is_reference() {
                "Placeholder audio."
            } else {
                "Test audio, not a trained model's."
            },
            esc(&n)
        );
    }
    statistics_section(&mut h, report);
    // Everything here is read back from dataset.json, so it is escaped like any other text.
    let _ = write!(h, "<h2>Inputs</h2><table><tr><td>manifest sha256</td><td><code>{}</code></td></tr><tr><td>plan hash</td><td><code>{}</code></td></tr><tr><td>model pack</td><td>{} {} <code>{}</code></td></tr><tr><td>generator</td><td>{}</td></tr>", esc(&d.build.manifest_sha256), esc(&d.build.plan_hash), esc(&d.build.pack_id), esc(&d.build.pack_version), esc(&d.build.pack_sha256), esc(&d.build.generator));
    model_rows(&mut h, &d.model);
    let empty: u64 = d.datasets.iter().map(|x| x.empty_text).sum();
    if empty > 0 {
        let _ = write!(
            h,
            "<tr><td>empty text</td><td>{empty} episodes have no instruction: the model was conditioned on the empty text for them</td></tr>"
        );
    }
    if let Some(r) = report.runs.first() {
        let _ = write!(
            h,
            "<tr><td>runtime</td><td>{} ({}) <code>{}</code></td></tr>",
            esc(&r.runtime_library),
            esc(&r.provider),
            esc(&r.runtime_sha256)
        );
    }
    h.push_str("</table><h2>Episodes per source dataset</h2><table><tr><th>dataset</th><th>version</th><th>control Hz</th><th>camera</th><th>unreadable while planning</th><th>planned</th><th>written</th><th>skipped</th><th>steps</th><th>audio s</th></tr>");
    for x in &d.datasets {
        let _ = write!(h, "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{:.1}</td></tr>", esc(&x.name), esc(&x.version), x.control_hz, esc(&x.camera), x.unreadable.len(), x.planned, x.written, x.skipped, x.steps, x.audio_seconds);
    }
    h.push_str("</table>");
    if d.datasets.iter().any(|x| !x.unreadable.is_empty()) {
        h.push_str("<h2>Unreadable while planning</h2><p>Source records and shard files that planning read and refused: no episode came from them, so they have no episode index.</p><table><tr><th>dataset</th><th>record</th></tr>");
        for x in &d.datasets {
            for r in &x.unreadable {
                let _ = write!(
                    h,
                    "<tr><td>{}</td><td style=\"text-align:left;white-space:pre-wrap\">{}</td></tr>",
                    esc(&x.name),
                    esc(r)
                );
            }
        }
        h.push_str("</table>");
    }
    if d.datasets.iter().any(|x| !x.warnings.is_empty()) {
        h.push_str("<h2>Warnings</h2><p>Episodes that were written, but not as the source holds them.</p><table><tr><th>dataset</th><th>warning</th></tr>");
        for x in &d.datasets {
            for w in &x.warnings {
                let _ = write!(
                    h,
                    "<tr><td>{}</td><td style=\"text-align:left;white-space:pre-wrap\">{}</td></tr>",
                    esc(&x.name),
                    esc(w)
                );
            }
        }
        h.push_str("</table>");
    }
    if !d.skipped.is_empty() {
        h.push_str("<h2>Skipped episodes</h2><table><tr><th>episode</th><th>dataset</th><th>identity</th><th>reason</th></tr>");
        for s in &d.skipped {
            let _ = write!(
                h,
                "<tr><td>{}</td><td>{}</td><td>{}</td><td style=\"text-align:left\">{}</td></tr>",
                s.episode_index,
                esc(&s.dataset),
                esc(&s.identity),
                esc(&s.reason)
            );
        }
        h.push_str("</table>");
    }
    h.push_str("<h2>Audio</h2><div class=\"plots\">");
    h.push_str(&plots::histogram("Episode duration", "s", &dur, 20));
    h.push_str(&plots::histogram("Loudness (RMS)", "dBFS", &rms, 20));
    h.push_str(&plots::histogram("Peak", "", &peak, 20));
    h.push_str(&plots::histogram("Clipped sample fraction", "", &clip, 20));
    h.push_str(&plots::histogram(
        "Silent 10 ms frame fraction",
        "",
        &silent,
        20,
    ));
    h.push_str("</div>");
    sync_section(&mut h, &report.sync_check, audio);
    if let Some(m) = &report.sync_model {
        sync_model_section(&mut h, &report.sync_check, m);
    }
    runs_section(&mut h, &report.runs);
    h.push_str("</body></html>\n");
    h
}

/// The paper's statistics table, computed from this build, and the episodes per skill.
fn statistics_section(h: &mut String, report: &Report) {
    let d = &report.dataset;
    let episodes: u64 = d.datasets.iter().map(|x| x.written).sum();
    let hours: f64 = d.datasets.iter().map(|x| x.audio_seconds).sum::<f64>() / 3600.0;
    let other = report
        .skills
        .get(crate::skills::OTHER)
        .copied()
        .unwrap_or(0);
    let named = report
        .skills
        .keys()
        .filter(|k| *k != crate::skills::OTHER)
        .count();
    let _ = write!(h, "<h2>Statistics</h2><table><tr><td>episodes</td><td>{episodes}</td></tr><tr><td>skills</td><td>{named} (of {} in manifests/skills.yaml; {other} episodes matched none: <code>other</code>)</td></tr><tr><td>source datasets</td><td>{}</td></tr><tr><td>hours of audio (16 kHz)</td><td>{hours:.2}</td></tr><tr><td>modalities</td><td>RGB video, 16 kHz audio, proprioception, actions, language (every source feature is kept)</td></tr><tr><td>robots</td><td>{}</td></tr><tr><td>robot mass</td><td>{}</td></tr></table>", crate::skills::taxonomy().len(), d.datasets.len(), esc(&robots_line(&report.robots)), esc(&report.robot_mass.line()));
    if report.skills.is_empty() {
        return;
    }
    let mut by: Vec<(&String, &u64)> = report.skills.iter().collect();
    by.sort_by(|a, b| b.1.cmp(a.1).then(a.0.cmp(b.0)));
    h.push_str("<h2>Episodes per skill</h2><table><tr><th>skill</th><th>episodes</th></tr>");
    for (k, n) in by {
        let _ = write!(h, "<tr><td>{}</td><td>{n}</td></tr>", esc(k));
    }
    h.push_str("</table>");
}

/// The sync-check part of the page: verdict counts, the offset distribution, resolutions,
/// and the flagged episodes.
/// The learned sync model beside the check, per dataset: the check's verdicts, the model's
/// DeSync, and the episodes where they disagree.
fn sync_model_section(
    h: &mut String,
    s: &SyncSummary,
    m: &crate::audit::second_opinion::ModelReport,
) {
    let _ = write!(
        h,
        "<h3>Second opinion: {} ({})</h3><p>Offsets of {:.1} s windows in 0.2 s classes (the first and, when longer, the last window of each episode): it cannot see the check's 100 ms, so read it as a dataset-level figure; where the two disagree, look.{}</p>",
        esc(&m.id),
        esc(&m.model),
        m.window_s,
        if m.random_init {
            " <b>Random weights: its offsets mean nothing.</b>"
        } else {
            ""
        }
    );
    table(
        h,
        &[
            "dataset @ Hz",
            "check: in / out / inconclusive",
            "model: judged",
            "too short",
            "DeSync",
            "agree",
            "disagree",
        ],
        m.groups.iter().map(|g| {
            let check = s
                .per_dataset
                .iter()
                .find(|d| d.dataset == g.dataset)
                .map_or_else(String::new, |d| {
                    format!("{} / {} / {}", d.in_sync, d.out_of_sync, d.inconclusive)
                });
            vec![
                format!("{} @ {}", g.dataset, g.control_hz),
                check,
                (g.episodes - g.too_short - g.failed).to_string(),
                g.too_short.to_string(),
                g.desync_s.map_or("n/a".into(), |v| format!("{v:.3} s")),
                g.agree.to_string(),
                g.disagree.to_string(),
            ]
        }),
    );
    let disagree: Vec<String> = m
        .episodes
        .iter()
        .filter(|e| e.agrees == Some(false))
        .map(|e| format!("{} {}", e.dataset, e.episode_index))
        .collect();
    if !disagree.is_empty() {
        let _ = write!(h, "<p>They disagree on: {}.</p>", esc(&disagree.join(", ")));
    }
}

pub(super) fn sync_section(h: &mut String, s: &SyncSummary, audio: &[(String, EpisodeAudio)]) {
    h.push_str("<h2>Synchronization check</h2>");
    if s.checked == 0 {
        h.push_str("<p>No episode of this build carries a sync check.</p>");
        return;
    }
    let _ = write!(
        h,
        "<p>Audio-to-video offset of every written episode, estimated from the frames' impacts against audio onsets (tolerance {:.0} ms). {} checked: <b>{}</b> in sync, <b>{}</b> out of sync, {} inconclusive (why, per dataset, below){}.</p>",
        s.tolerance_ms,
        s.checked,
        s.in_sync,
        s.out_of_sync,
        s.inconclusive,
        if s.in_sync + s.out_of_sync > 0 {
            format!(
                "; of the conclusive checks, {} are in sync",
                share(s.in_sync as u64, (s.in_sync + s.out_of_sync) as u64)
            )
        } else {
            String::new()
        }
    );
    h.push_str("<p>Resolution (one control period; finer offsets are interpolated, not seen): ");
    let res: Vec<String> = s
        .resolutions
        .iter()
        .map(|r| format!("{:.0} ms: {} episodes", r.resolution_ms, r.episodes))
        .collect();
    h.push_str(&esc(&res.join(", ")));
    h.push_str("</p>");
    // Per dataset, with why the undecided ones are undecided and how far the check can be
    // trusted there: its rate on the dataset's own tracks moved by known shifts.
    h.push_str("<p>Per dataset, the offset is the one figure to quote: the median of its conclusive checks with a distribution-free 95% interval. The last column is the check measured on that data: every episode's own track, shifted by -500, -200, +200 and +500 ms (circularly, so no gap gives the shift away) and checked again. Where shifts go uncaught, an in-sync verdict there says little.</p>");
    frame_note(h, s);
    table(
        h,
        &[
            "dataset",
            "frame ms",
            "in sync",
            "out of sync",
            "inconclusive",
            "why inconclusive",
            "offset (median, 95% interval)",
            "own track shifted +-200/+-500 ms: caught",
        ],
        s.per_dataset.iter().map(|d| {
            let why: Vec<String> = d
                .inconclusive_why
                .iter()
                .map(|(k, n)| format!("{} {n}", k.replace('_', " ")))
                .collect();
            vec![
                d.dataset.clone(),
                format!(
                    "{:.0}{}",
                    d.frame_ms,
                    if d.frame_limited() {
                        " (over the tolerance)"
                    } else {
                        ""
                    }
                ),
                d.in_sync.to_string(),
                d.out_of_sync.to_string(),
                d.inconclusive.to_string(),
                why.join(", "),
                d.pooled
                    .map_or_else(|| "no conclusive check".into(), |p| p.to_text()),
                probe_cell(d),
            ]
        }),
    );
    h.push_str("<div class=\"plots\">");
    let offsets = conclusive_offsets(audio);
    h.push_str(&plots::histogram(
        "Estimated offset (conclusive checks)",
        "ms",
        &offsets,
        20,
    ));
    h.push_str("</div>");
    if !s.flagged.is_empty() {
        h.push_str("<h3>Out of sync</h3>");
        table(
            h,
            &[
                "dataset",
                "episode",
                "offset ms",
                "correlation",
                "peak/sidelobe",
                "resolution ms",
            ],
            s.flagged.iter().map(|f| {
                vec![
                    f.dataset.clone(),
                    f.episode_index.to_string(),
                    format!("{:.0}", f.check.offset_ms),
                    format!("{:.2}", f.check.correlation),
                    format!("{:.1}", f.check.peak_to_sidelobe),
                    format!("{:.0}", f.check.resolution_ms),
                ]
            }),
        );
    }
}

/// The runs table and the CPU time per stage, when workers left run reports.
fn runs_section(h: &mut String, runs: &[RunFigures]) {
    if runs.is_empty() {
        return;
    }
    h.push_str("<h2>Runs</h2><table><tr><th>worker</th><th>jobs</th><th>planning s</th><th>episodes</th><th>wall s</th><th>episodes/s</th><th>audio-s/s</th><th>peak RSS MB</th></tr>");
    for r in runs {
        let from = if r.plan_from_cache {
            "plan cache"
        } else {
            "records"
        };
        let _ = write!(h, "<tr><td>{}/{}</td><td>{}</td><td>{:.2} ({from})</td><td>{}</td><td>{:.2}</td><td>{:.2}</td><td>{:.1}</td><td>{:.0}</td></tr>", r.worker, r.workers, r.jobs, r.planning_s, r.episodes, r.wall_s, r.episodes as f64 / r.wall_s.max(1e-9), r.audio_seconds / r.wall_s.max(1e-9), r.peak_rss_mb);
    }
    h.push_str("</table><div class=\"plots\">");
    let sum = |f: fn(&RunFigures) -> f64| runs.iter().map(f).sum::<f64>();
    let stages = vec![
        ("read + decode".to_string(), sum(|r| r.read_decode_s)),
        ("frame prep".to_string(), sum(|r| r.frame_prep_s)),
        ("model inputs".to_string(), sum(|r| r.inputs_s)),
        ("model (ORT)".to_string(), sum(|r| r.model_s)),
        ("crossfade".to_string(), sum(|r| r.assemble_s)),
        ("resample + align".to_string(), sum(|r| r.align_s)),
        ("sync check".to_string(), sum(|r| r.sync_check_s)),
        ("write".to_string(), sum(|r| r.write_s)),
    ];
    h.push_str(&plots::bars(
        "CPU time per stage (summed over threads)",
        &stages,
    ));
    h.push_str("</div>");
    model_work_section(h, runs);
}

/// Model-seconds computed against audio-seconds kept, per dataset over every run: the
/// padding the fixed windows cost, and how full the model's batches were.
fn model_work_section(h: &mut String, runs: &[RunFigures]) {
    let mut by: std::collections::BTreeMap<&str, ModelWork> = std::collections::BTreeMap::new();
    for w in runs.iter().flat_map(|r| &r.model_work) {
        let t = by.entry(&w.dataset).or_default();
        t.episodes += w.episodes;
        t.windows += w.windows;
        t.model_seconds += w.model_seconds;
        t.audio_seconds += w.audio_seconds;
    }
    if by.is_empty() {
        return;
    }
    h.push_str("<h2>Model work</h2><p>Model-seconds are the windows the model generated; audio-seconds are what the tracks keep. Their ratio is the padding the windows cost (1.0 = none).</p><table><tr><th>dataset</th><th>episodes</th><th>windows</th><th>model s</th><th>audio s kept</th><th>model s / audio s</th></tr>");
    for (name, w) in &by {
        let _ = write!(
            h,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{:.1}</td><td>{:.1}</td><td>{:.2}</td></tr>",
            esc(name),
            w.episodes,
            w.windows,
            w.model_seconds,
            w.audio_seconds,
            w.model_seconds / w.audio_seconds.max(1e-9)
        );
    }
    let batches: u64 = runs.iter().map(|r| r.batches).sum();
    let fill = runs
        .iter()
        .map(|r| r.batch_fill * r.batches as f64)
        .sum::<f64>()
        / (batches.max(1) as f64);
    let _ = write!(h, "</table><p>{batches} model runs; batch fill {:.0}% (windows per run over the batch size).</p>", 100.0 * fill);
    // Each worker runs its stages in turn, so the model waits while its inputs are read,
    // decoded, resized and turned into tensors: that share is what a GPU would idle.
    let sum = |f: fn(&RunFigures) -> f64| runs.iter().map(f).sum::<f64>();
    let model = sum(|r| r.model_s);
    let feed = sum(|r| r.read_decode_s + r.frame_prep_s + r.inputs_s);
    let _ = write!(
        h,
        "<p>The model ran {model:.1} s and waited {feed:.1} s for its inputs (read and decode, resize, noise and tensors: {:.0}% of the two), summed over workers.</p>",
        100.0 * feed / (model + feed).max(1e-9)
    );
}

/// "Franka (1200 episodes), WidowX (300 episodes)": most episodes first.
fn robots_line(robots: &std::collections::BTreeMap<String, u64>) -> String {
    let mut by: Vec<(&String, &u64)> = robots.iter().collect();
    by.sort_by(|a, b| b.1.cmp(a.1).then(a.0.cmp(b.0)));
    let parts: Vec<String> = by
        .iter()
        .map(|(r, n)| format!("{r} ({n} episodes)"))
        .collect();
    format!("{}: {}", by.len(), parts.join(", "))
}

/// An HTML table; every cell is escaped.
/// A dataset's probe figures: shifts caught among those decided, and the undecided.
fn probe_cell(d: &crate::report::DatasetSync) -> String {
    let p = &d.shifts_probed;
    match d.shifts_caught_share() {
        _ if d.probed_episodes == 0 => "not probed (an older build)".to_string(),
        None => format!("none decided ({} undecided)", p.inconclusive),
        Some(_) => format!(
            "{} of the decided; {} undecided",
            share(p.caught as u64, (p.caught + p.missed) as u64),
            p.inconclusive
        ),
    }
}

/// The datasets whose control period is longer than the tolerance, said once.
fn frame_note(h: &mut String, s: &SyncSummary) {
    let limited: Vec<String> = s
        .per_dataset
        .iter()
        .filter(|d| d.frame_limited())
        .map(|d| format!("{} ({:.0} ms a frame)", d.dataset, d.frame_ms))
        .collect();
    if !limited.is_empty() {
        let _ = write!(
            h,
            "<p><b>Frame-limited:</b> one control period is longer than the {:.0} ms tolerance in {}: an offset under one frame is not seen there, so the check judges those datasets by one frame, not by {:.0} ms.</p>",
            s.tolerance_ms,
            esc(&limited.join(", ")),
            s.tolerance_ms
        );
    }
}

/// "100.0% (2 of 2; 95% interval 34.2-100.0%)": a share is never shown without its count
/// and its Wilson interval, so a rate from two checks reads as what it is.
fn share(k: u64, n: u64) -> String {
    let p = crate::interval::Proportion::of(k, n);
    match (p.p, p.wilson95) {
        (Some(v), Some((lo, hi))) => format!(
            "{} ({k} of {n}; 95% interval {:.1}-{:.1}%)",
            crate::report::percent(v),
            100.0 * lo,
            100.0 * hi
        ),
        _ => format!("none of {n}"),
    }
}

fn table(h: &mut String, headers: &[&str], rows: impl Iterator<Item = Vec<String>>) {
    h.push_str("<table><tr>");
    for c in headers {
        let _ = write!(h, "<th>{}</th>", esc(c));
    }
    h.push_str("</tr>");
    for row in rows {
        h.push_str("<tr>");
        for c in row {
            let _ = write!(h, "<td>{}</td>", esc(&c));
        }
        h.push_str("</tr>");
    }
    h.push_str("</table>");
}
