//! The fresh-machine rules of the scripts: packages decided by dpkg status from one list, a
//! missing prerequisite named in one line, and no file probes for what a package provides.

use std::path::Path;

use crate::util;

/// A `dpkg-query` that reports `missing` as not installed and everything else as installed.
fn fake_dpkg(dir: &Path, missing: &[&str]) {
    let script = format!(
        "#!/bin/sh\n# args: -W -f=FORMAT NAME\nfor n in {}; do [ \"$3\" = \"$n\" ] && {{ echo 'dpkg-query: no packages found matching' \"$3\" >&2; exit 1; }}; done\nprintf 'install ok installed'\n",
        missing.join(" ")
    );
    let p = dir.join("dpkg-query");
    std::fs::write(&p, script).unwrap();
    use std::os::unix::fs::PermissionsExt as _;
    std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).unwrap();
}

fn setup_check(missing: &[&str], extra: &[&str]) -> (i32, String) {
    let tmp = tempfile::tempdir().unwrap();
    fake_dpkg(tmp.path(), missing);
    let path = format!(
        "{}:{}",
        tmp.path().display(),
        std::env::var("PATH").unwrap()
    );
    let out = std::process::Command::new("bash")
        .arg(util::repo().join("scripts/setup.sh"))
        .arg("--check")
        .args(extra)
        .env("PATH", path)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

#[test]
fn a_missing_build_package_is_named_in_one_line_before_any_build() {
    // The image has libclang-cpp14 (libclang-cpp.so.14) but not libclang-dev: a file glob
    // saw a libclang, the package check does not.
    let (code, err) = setup_check(&["libclang-dev"], &[]);
    assert_eq!(code, 2, "{err}");
    assert_eq!(err.lines().count(), 1, "one line: {err}");
    assert!(
        err.contains("libclang-dev") && err.contains("apt-get install"),
        "{err}"
    );
    // Test packages are asked for only with --tests.
    let (code, err) = setup_check(&["chromium"], &[]);
    assert_eq!(code, 0, "{err}");
    let (code, err) = setup_check(&["chromium", "munge"], &["--tests"]);
    assert_eq!(code, 2);
    assert!(err.contains("chromium munge"), "{err}");
    let (code, err) = setup_check(&[], &["--tests"]);
    assert_eq!((code, err.as_str()), (0, ""));
}

/// Every shell script of the repo.
fn scripts() -> Vec<(String, String)> {
    let mut out = Vec::new();
    let mut stack = vec![
        util::repo().join("scripts"),
        util::repo().join("tests"),
        util::repo().join("pipelines"),
    ];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "sh" || x == "sbatch") {
                let rel = p.strip_prefix(util::repo()).unwrap().display().to_string();
                out.push((rel, std::fs::read_to_string(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn apt_packages_are_installed_in_one_place_from_the_one_list() {
    let list = std::fs::read_to_string(util::repo().join("scripts/packages.sh")).unwrap();
    for (file, text) in scripts() {
        for (n, line) in text.lines().enumerate() {
            let code = line.split('#').next().unwrap_or("");
            // A message may tell the user the command; only a call installs.
            if code.contains("apt-get install") && !code.trim_start().starts_with("echo") {
                assert!(
                    file == "scripts/setup.sh" || file == "scripts/fresh-check.sh",
                    "{file}:{}: installs with apt outside setup: {line}",
                    n + 1
                );
                assert!(
                    code.contains("\"${need[@]}\"") || code.contains("\"${known[@]}\""),
                    "{file}:{}: installs packages not taken from scripts/packages.sh: {line}",
                    n + 1
                );
            }
            // Probes for files a package provides decide wrongly when another package
            // provides a file of that name (libclang-cpp14 and libclang*.so).
            for probe in [
                "ls /usr/lib",
                "ls /usr/include",
                "pkg-config --exists",
                "command -v sbatch",
                "command -v chromium",
                "command -v ffprobe",
                "command -v munged",
            ] {
                assert!(
                    !code.contains(probe),
                    "{file}:{}: probes a file instead of a package's dpkg status: {line}",
                    n + 1
                );
            }
        }
    }
    // Each package is named once.
    let names: Vec<&str> = list
        .lines()
        .filter_map(|l| l.trim().strip_prefix('"'))
        .map(|l| l.split_whitespace().next().unwrap())
        .collect();
    let mut unique = names.clone();
    unique.sort();
    unique.dedup();
    assert_eq!(
        unique.len(),
        names.len(),
        "a package is named twice: {names:?}"
    );
    for needed in [
        "libclang-dev",
        "libavcodec-dev",
        "pkg-config",
        "ffmpeg",
        "chromium",
        "slurm-wlm",
        "munge",
    ] {
        assert!(
            names.contains(&needed),
            "{needed} is not in scripts/packages.sh"
        );
    }
}

#[test]
fn the_image_package_list_lacks_what_setup_must_install() {
    // scripts/fresh-check.sh stands in for the image with this list: it must not already hold
    // what the build needs, or the check would prove nothing.
    let image =
        std::fs::read_to_string(util::repo().join("scripts/fresh/image-packages.txt")).unwrap();
    let names: Vec<&str> = image.lines().filter(|l| !l.starts_with('#')).collect();
    assert!(names.len() > 500, "{} packages", names.len());
    assert!(names.contains(&"libclang-cpp14") && names.contains(&"llvm-14"));
    for absent in [
        "libclang-dev",
        "libclang1-14",
        "libavcodec-dev",
        "chromium",
        "slurm-wlm",
    ] {
        assert!(!names.contains(&absent), "the image list holds {absent}");
    }
}

/// scripts/gpu-check.sh on the CPU provider, as CI runs it so the GPU path cannot rot: the
/// twin pack's windows timed, the CPU stages beside them; a cuda run without a driver, or a
/// wrong argument, is refused in one line.
#[test]
fn the_gpu_check_runs_on_the_cpu_provider_and_refuses_what_it_cannot_run() {
    let run = |args: &[&str], path: Option<&str>| {
        let mut c = std::process::Command::new("bash");
        c.arg(util::repo().join("scripts/gpu-check.sh"))
            .args(args)
            .env("OXS_BIN", env!("CARGO_BIN_EXE_openx-sound"));
        if let Some(p) = path {
            c.env("PATH", p);
        }
        let out = c.output().unwrap();
        (
            out.status.code().unwrap_or(-1),
            String::from_utf8_lossy(&out.stdout).into_owned(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let (code, out, err) = run(&["--provider", "cpu", "--episodes", "1"], None);
    assert_eq!(code, 0, "{out}{err}");
    assert!(
        out.contains("mmaudio-twin: ")
            && out.contains(" windows on cpu: model ")
            && out.contains(" s per window; CPU stages ")
            && out.contains("model waited on the CPU: ")
            && out.trim_end().ends_with("gpu-check: ok"),
        "{out}"
    );
    let (code, _, err) = run(&["--provider", "tpu"], None);
    assert_eq!(code, 2, "{err}");
    // No nvidia-smi on PATH: a cuda check says there is no driver.
    let (code, _, err) = run(&["--provider", "cuda"], Some("/usr/bin:/bin"));
    if !Path::new("/usr/bin/nvidia-smi").exists() {
        assert_eq!(code, 2, "{err}");
        assert!(err.contains("no NVIDIA driver"), "{err}");
    }
}
