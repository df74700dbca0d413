//! The annotator page in a real headless Chromium (Debian's), served from 127.0.0.1: every
//! preview decodes (picture and sound) with the episode's duration, answers are kept in
//! localStorage, and Export yields the sheet's CSV. A screenshot is saved for a person.

use std::io::{BufRead as _, BufReader, Read as _, Write as _};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde_json::Value;

use crate::audit::shared_audit;

/// Plays every video of the page in its iframe, answers the first item, exports, and writes
/// what it saw into `#result`. The slow image keeps the load event (and so Chromium's
/// `--dump-dom`) waiting while the media plays in real time.
const HARNESS: &str = r#"<!doctype html><html><body>
<iframe id="f" src="/annotator-1/index.html" width="1400" height="900"></iframe>
<pre id="result">pending</pre>
<img src="/__slow">
<script>
const f = document.getElementById("f");
f.addEventListener("load", async () => {
  const d = f.contentDocument, w = f.contentWindow;
  // Media load as items come into view: bring every one in.
  for (const s of d.querySelectorAll("section.item")) w.show(s);
  const videos = [...d.querySelectorAll("video")];
  for (const v of videos) { v.preload = "auto"; v.play().catch(() => {}); }
  await new Promise(r => setTimeout(r, 3000));
  const stats = videos.map(v => ({ src: v.getAttribute("src"), width: v.videoWidth, duration: v.duration,
    frames: v.webkitDecodedFrameCount, audio: v.webkitAudioDecodedByteCount, error: v.error && v.error.code }));
  const first = d.querySelector("section.item").id;
  d.querySelector(`input[name="${first}:synchronized"][value="yes"]`).click();
  d.querySelector(`input[name="${first}:relevant"][value="no"]`).click();
  d.getElementById("export").click();
  const stored = Object.keys(w.localStorage).map(k => [k, w.localStorage.getItem(k)]);
  document.getElementById("result").textContent = JSON.stringify({ stats, first,
    csv: d.getElementById("csv-out").value, stored });
});
</script></body></html>"#;

/// Opens a 525-item page at 1440 px, times it, answers by keyboard alone and reports.
const BIG_HARNESS: &str = r#"<!doctype html><html><body>
<iframe id="f" src="/annotator-1/index.html" width="1440" height="900"></iframe>
<pre id="result">pending</pre>
<img src="/__slow">
<script>
const t0 = performance.now();
const f = document.getElementById("f");
let report = null;
f.addEventListener("load", () => {
  if (report) {
    // Reloaded: the page comes back to the clip it was on.
    const d = f.contentDocument;
    report.afterReload = d.querySelector("section.current").id;
    document.getElementById("result").textContent = JSON.stringify(report);
    return;
  }
  const opened = performance.now() - t0;
  const d = f.contentDocument, w = f.contentWindow;
  const sections = [...d.querySelectorAll("section.item")];
  const withSrc = () => [...d.querySelectorAll("video")].filter(v => v.getAttribute("src")).length;
  const loadedAtOpen = withSrc();
  const key = k => d.dispatchEvent(new w.KeyboardEvent("keydown", { key: k, bubbles: true, cancelable: true }));
  key("y"); key("n");          // item 1: yes, no; item 2 comes up
  const afterFirst = d.querySelector("section.current").id;
  key("u"); key("y");          // item 2: unsure, yes; item 3 comes up
  key("j");                    // skip to item 4
  key("y"); key("y");          // item 4; item 5 comes up
  key("g");                    // next unanswered after 5: item 6
  const afterG = d.querySelector("section.current").id;
  for (let i = 0; i < 300; i++) key("j");
  const far = d.querySelector("section.current");
  const head = d.querySelector("header").getBoundingClientRect();
  const box = far.getBoundingClientRect();
  const notes = sections[0].querySelector("textarea").getBoundingClientRect();
  const qcol = sections[0].lastElementChild;
  report = {
    opened, loadedAtOpen, afterFirst, afterG, far: far.id, farTop: box.top, headBottom: head.bottom,
    farLoaded: !!far.querySelector("video").getAttribute("src"),
    loadedAfter: withSrc(), done: sections.map(s => s.classList.contains("done")),
    todo: sections.map(s => s.classList.contains("todo")),
    imgWidth: sections[0].querySelector("img").getBoundingClientRect().width,
    notesRight: notes.right, sectionRight: sections[0].getBoundingClientRect().right,
    qOverflow: qcol.scrollWidth - qcol.clientWidth, pageOverflow: d.documentElement.scrollWidth - d.documentElement.clientWidth,
    csv: w.buildCsv(), ids: sections.map(s => s.id) };
  w.location.reload();
});
</script></body></html>"#;

/// A tiny file server on loopback: the audit folder, the harness, and a slow image. Ranges
/// are answered (Chromium's media stack asks for them).
fn serve(root: PathBuf) -> u16 {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    std::thread::spawn(move || {
        for stream in listener.incoming().flatten() {
            let root = root.clone();
            std::thread::spawn(move || {
                let _ = answer(stream, &root);
            });
        }
    });
    port
}

fn answer(mut s: TcpStream, root: &Path) -> std::io::Result<()> {
    s.set_read_timeout(Some(Duration::from_secs(30)))?;
    let mut r = BufReader::new(s.try_clone()?);
    loop {
        let mut line = String::new();
        if r.read_line(&mut line)? == 0 {
            return Ok(());
        }
        let path = line.split_whitespace().nth(1).unwrap_or("/").to_string();
        let mut range: Option<(u64, Option<u64>)> = None;
        loop {
            let mut h = String::new();
            r.read_line(&mut h)?;
            if h.trim().is_empty() {
                break;
            }
            if let Some(v) = h.to_ascii_lowercase().strip_prefix("range: bytes=") {
                let (a, b) = v.trim().split_once('-').unwrap_or(("0", ""));
                range = Some((a.parse().unwrap_or(0), b.parse().ok()));
            }
        }
        let path = path.split('?').next().unwrap_or("/");
        let (body, kind): (Vec<u8>, &str) = match path {
            "/__harness.html" => (HARNESS.as_bytes().to_vec(), "text/html"),
            "/__big.html" => (BIG_HARNESS.as_bytes().to_vec(), "text/html"),
            "/__slow" => {
                std::thread::sleep(Duration::from_secs(7));
                (b"GIF89a\x01\x00\x01\x00\x00\x00\x00;".to_vec(), "image/gif")
            }
            p => {
                let file = root.join(p.trim_start_matches('/'));
                let kind = match file.extension().and_then(|e| e.to_str()) {
                    Some("html") => "text/html",
                    Some("mp4") => "video/mp4",
                    Some("png") => "image/png",
                    _ => "application/octet-stream",
                };
                match std::fs::read(&file) {
                    Ok(b) => (b, kind),
                    Err(_) => {
                        s.write_all(b"HTTP/1.1 404 Not Found\r\nContent-Length: 0\r\n\r\n")?;
                        continue;
                    }
                }
            }
        };
        let total = body.len() as u64;
        let (status, start, end) = match range {
            Some((a, b)) if a < total => (
                "206 Partial Content",
                a,
                b.unwrap_or(total - 1).min(total - 1),
            ),
            _ => ("200 OK", 0, total.saturating_sub(1)),
        };
        let part = if total == 0 {
            &body[..]
        } else {
            &body[start as usize..=end as usize]
        };
        let mut head = format!(
            "HTTP/1.1 {status}\r\nContent-Type: {kind}\r\nContent-Length: {}\r\nAccept-Ranges: bytes\r\n",
            part.len()
        );
        if status.starts_with("206") {
            head += &format!("Content-Range: bytes {start}-{end}/{total}\r\n");
        }
        head += "\r\n";
        s.write_all(head.as_bytes())?;
        s.write_all(part)?;
    }
}

fn chromium(args: &[&str]) -> std::process::Output {
    let profile = tempfile::tempdir().unwrap();
    let mut cmd = std::process::Command::new("chromium");
    cmd.args([
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--autoplay-policy=no-user-gesture-required",
    ])
    .arg(format!("--user-data-dir={}", profile.path().display()))
    .args(args);
    let mut child = cmd
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("chromium (Debian's; scripts/setup.sh installs it)");
    // Bounded: a hung browser fails the test instead of holding CI.
    let deadline = std::time::Instant::now() + Duration::from_secs(120);
    loop {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        if std::time::Instant::now() > deadline {
            child.kill().ok();
            panic!("chromium did not finish in 120 s");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let mut out = Vec::new();
    child.stdout.take().unwrap().read_to_end(&mut out).unwrap();
    let mut err = Vec::new();
    child.stderr.take().unwrap().read_to_end(&mut err).unwrap();
    std::process::Output {
        status: child.wait().unwrap(),
        stdout: out,
        stderr: err,
    }
}

/// What a harness wrote into `#result`, from Chromium's dumped DOM.
fn harness_result(out: &std::process::Output) -> Value {
    let dom = String::from_utf8_lossy(&out.stdout);
    let result = dom
        .split("<pre id=\"result\">")
        .nth(1)
        .and_then(|r| r.split("</pre>").next())
        .unwrap_or("");
    serde_json::from_str(&unescape(result)).unwrap_or_else(|e| {
        panic!(
            "no result from the page ({e}): {result:?}\n{}",
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

fn unescape(s: &str) -> String {
    s.replace("&quot;", "\"")
        .replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&#39;", "'")
        .replace("&amp;", "&")
}

#[test]
fn the_annotator_page_plays_every_preview_keeps_answers_and_exports_the_csv() {
    let dir = shared_audit();
    let key = openx_sound::audit::key::Key::read(&dir.join("key.json")).unwrap();
    let port = serve(dir.to_path_buf());
    let out = chromium(&[
        "--dump-dom",
        &format!("http://127.0.0.1:{port}/__harness.html"),
    ]);
    let r = harness_result(&out);
    let stats = r["stats"].as_array().unwrap();
    assert_eq!(stats.len(), key.items.len());
    for v in stats {
        let id = v["src"]
            .as_str()
            .unwrap()
            .trim_start_matches("../media/")
            .trim_end_matches(".mp4");
        let item = key.item(id).unwrap();
        let fc: f64 = item.control_hz.parse().unwrap();
        let want = item.num_steps as f64 / fc;
        assert!(v["width"].as_u64().unwrap() > 0, "{v}: no picture decoded");
        assert!(
            (v["duration"].as_f64().unwrap() - want).abs() <= 1.0 / fc,
            "{v}: episode lasts {want} s"
        );
        assert!(
            v["frames"].as_u64().unwrap() > 0,
            "{v}: no video frames decoded"
        );
        assert!(v["audio"].as_u64().unwrap() > 0, "{v}: no audio decoded");
        assert!(v["error"].is_null(), "{v}");
    }
    // Answers are kept as given, and the export is the sheet with them filled in.
    let first = r["first"].as_str().unwrap();
    let stored = r["stored"].to_string();
    assert!(
        stored.contains(&key.audit_id) && stored.contains(first),
        "{stored}"
    );
    let csv = r["csv"].as_str().unwrap();
    let blank = std::fs::read_to_string(dir.join("annotator-1/sheet.csv")).unwrap();
    let (got, want): (Vec<&str>, Vec<&str>) = (csv.lines().collect(), blank.lines().collect());
    assert_eq!(got.len(), want.len());
    assert_eq!(got[0], want[0]);
    for (g, w) in got.iter().zip(&want).skip(1) {
        if w.contains(first) {
            assert_eq!(*g, w.replace(",,,", ",yes,no,"), "the answered row");
        } else {
            assert_eq!(g, w);
        }
    }
    // A picture of the page for a person to look at.
    let shot = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("annotator-page.png");
    std::fs::remove_file(&shot).ok();
    let out = chromium(&[
        &format!("--screenshot={}", shot.display()),
        "--window-size=1500,1100",
        "--virtual-time-budget=3000",
        &format!("http://127.0.0.1:{port}/annotator-1/index.html"),
    ]);
    assert!(
        shot.metadata().is_ok_and(|m| m.len() > 20_000),
        "no screenshot: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn the_page_survives_any_text_in_its_items_and_runs_none_of_it() {
    use openx_sound::audit::sheets::{write_annotator_sheets, ItemView};
    let key = openx_sound::audit::key::Key::read(&shared_audit().join("key.json")).unwrap();
    let payloads = [
        "</script><script>window.PWNED=1</script>",
        "<!--<script>",
        "<script>window.PWNED=2",
        "]]> & <b>bold</b> \u{2028} \"quoted\"",
    ];
    let views: Vec<ItemView> = key
        .items
        .iter()
        .enumerate()
        .map(|(i, it)| ItemView {
            id: it.item_id.clone(),
            dataset: it.dataset.clone(),
            instruction: Some(payloads[i % payloads.len()].to_string()),
            steps: it.num_steps,
            fps: "10".into(),
            video: format!("media/{}.mp4", it.item_id),
            picture: format!("media/{}.png", it.item_id),
        })
        .collect();
    let tmp = tempfile::tempdir().unwrap();
    write_annotator_sheets(tmp.path(), &key, &views).unwrap();
    let page = tmp.path().join("annotator-1/index.html");
    let html = std::fs::read_to_string(&page).unwrap();
    let items = html
        .lines()
        .find(|l| l.starts_with("const ITEMS = "))
        .unwrap();
    assert!(!items[14..].contains('<'), "{items}");
    let out = chromium(&[
        "--dump-dom",
        "--virtual-time-budget=2000",
        &format!("file://{}", page.display()),
    ]);
    let dom = String::from_utf8_lossy(&out.stdout);
    // Every item is on the page, each instruction shown as text, and no payload ran.
    assert_eq!(
        dom.matches("<section class=\"item").count(),
        key.items.len(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for p in payloads {
        let shown = p
            .replace('&', "&amp;")
            .replace('<', "&lt;")
            .replace('>', "&gt;");
        assert!(dom.contains(&shown), "{p:?} not shown as text");
    }
    assert!(!dom.contains("<b>bold</b>") && !dom.contains("PWNED=1</script>"));
    assert!(dom.contains(&format!("0 of {} answered", key.items.len())));
}

#[test]
fn a_page_of_525_items_opens_in_seconds_over_http_and_is_answered_by_keyboard_alone() {
    use openx_sound::audit::key::AnnotatorOrder;
    use openx_sound::audit::sheets::{write_annotator_sheets, ItemView};
    let shared = shared_audit();
    let mut key = openx_sound::audit::key::Key::read(&shared.join("key.json")).unwrap();
    // 525 items (500 and 25 controls, the card's size), their media the shared audit's.
    let views: Vec<ItemView> = (0..525)
        .map(|i| {
            let real = &key.items[i % key.items.len()];
            ItemView {
                id: format!("item{i:04}"),
                dataset: real.dataset.clone(),
                instruction: Some(format!("instruction {i}")),
                steps: real.num_steps,
                fps: real.control_hz.clone(),
                video: format!("media/{}.mp4", real.item_id),
                picture: format!("media/{}.png", real.item_id),
            }
        })
        .collect();
    key.annotators = vec![AnnotatorOrder {
        name: "annotator-1".into(),
        items: views.iter().map(|v| v.id.clone()).collect(),
    }];
    let tmp = tempfile::tempdir().unwrap();
    write_annotator_sheets(tmp.path(), &key, &views).unwrap();
    std::os::unix::fs::symlink(shared.join("media"), tmp.path().join("media")).unwrap();
    let port = serve(tmp.path().to_path_buf());
    let out = chromium(&[
        "--dump-dom",
        "--window-size=1500,1000",
        &format!("http://127.0.0.1:{port}/__big.html"),
    ]);
    let r = harness_result(&out);
    let opened = r["opened"].as_f64().unwrap();
    println!(
        "525-item page opened in {opened:.0} ms over http, {} videos loading at open",
        r["loadedAtOpen"]
    );
    assert!(opened < 5000.0, "opened in {opened} ms");
    // Only what is near the view loads.
    let at_open = r["loadedAtOpen"].as_u64().unwrap();
    assert!((1..=20).contains(&at_open), "{at_open} videos at open");
    let ids: Vec<&str> = r["ids"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert_eq!(ids.len(), 525);
    assert_eq!(r["afterFirst"], ids[1]);
    assert_eq!(r["afterG"], ids[5]);
    assert_eq!(r["far"], ids[305]);
    assert_eq!(
        r["afterReload"], ids[305],
        "a reload keeps the current clip"
    );
    assert!(
        r["farLoaded"].as_bool().unwrap(),
        "the item scrolled to has its media"
    );
    // The sticky header does not cover the item scrolled to.
    assert!(
        r["farTop"].as_f64().unwrap() >= r["headBottom"].as_f64().unwrap() - 1.0,
        "{} under a header ending at {}",
        r["farTop"],
        r["headBottom"]
    );
    let done: Vec<bool> = r["done"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_bool().unwrap())
        .collect();
    let todo: Vec<bool> = r["todo"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_bool().unwrap())
        .collect();
    assert_eq!(&done[..6], &[true, true, false, true, false, false]);
    assert!(
        done.iter().zip(&todo).all(|(d, t)| d != t),
        "every item is marked one way"
    );
    assert_eq!(done.iter().filter(|d| **d).count(), 3);
    // Answers given by key are the sheet's.
    let csv = r["csv"].as_str().unwrap();
    let rows: Vec<Vec<&str>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    for (i, want) in [
        ("yes", "no"),
        ("unsure", "yes"),
        ("", ""),
        ("yes", "yes"),
        ("", ""),
    ]
    .iter()
    .enumerate()
    {
        assert_eq!(rows[i][2], ids[i]);
        assert_eq!((rows[i][4], rows[i][5]), *want, "row {i}: {:?}", rows[i]);
    }
    // At 1440 px the notes box and the questions fit their column, the page its width.
    assert!(r["notesRight"].as_f64().unwrap() <= r["sectionRight"].as_f64().unwrap());
    assert!(
        r["qOverflow"].as_f64().unwrap() <= 0.0,
        "questions overflow by {}",
        r["qOverflow"]
    );
    assert!(
        r["pageOverflow"].as_f64().unwrap() <= 0.0,
        "page overflows by {}",
        r["pageOverflow"]
    );
}
