//! The experiments' scripts and page writers (experiments/), run as their README says: the
//! page writers' own tests, and one script end to end on a tiny benchmark with this binary.

use super::*;

fn repository_root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
}

fn run_checked(command: &mut Command) -> Output {
    let out = command.output().unwrap_or_else(|e| {
        panic!("{command:?} does not start ({e}); python3 and bash are needed")
    });
    assert!(
        out.status.success(),
        "{command:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

#[test]
fn page_writers_pass_their_tests() {
    let out = run_checked(
        Command::new("python3")
            .args(["-B", "-m", "unittest", "discover", "-s", "experiments"])
            .current_dir(repository_root()),
    );
    // unittest reports on stderr; a discovery that found nothing would still succeed.
    let report = String::from_utf8_lossy(&out.stderr);
    assert!(
        report.contains("Ran ") && !report.contains("Ran 0 tests"),
        "{report}"
    );
}

#[test]
fn one_home_script_trains_evaluates_and_writes_its_page() {
    let dir = tempfile::tempdir().unwrap();
    let source = dir.path().join("bench");
    tiny(&source);
    let page = dir.path().join("one-home.md");
    run_checked(
        Command::new("bash")
            .arg("experiments/one-home.sh")
            .current_dir(repository_root())
            .env("BIN", env!("CARGO_BIN_EXE_neonav"))
            .env("COMMIT", "test")
            .env("NEONAV_LOG", "warn")
            .env("PYTHONDONTWRITEBYTECODE", "1")
            .env("SOURCE", &source)
            .env("DATA", dir.path().join("one-home"))
            .env("OUT", dir.path().join("runs"))
            .env("DOC", &page)
            .env("PRESET", "tiny")
            .env("TARGETS", "2")
            .env("STEPS", "4")
            .env("EVAL_EVERY", "2")
            .env("TASKS", "6"),
    );
    let page = std::fs::read_to_string(&page).unwrap();
    for row in [
        "| `ours`, `--center-input` |",
        "| `ours` |",
        "| `no-vg`, `--center-input` |",
        "| `random` |",
    ] {
        assert!(page.contains(row), "{row} missing from the page:\n{page}");
    }
    assert!(page.contains("at commit `test`"), "{page}");
    // Every trained run's short evaluations, at the two steps EVAL_EVERY gives.
    let curves = page
        .split_once("| run | 2 | 4 |\n|---|---|---|\n")
        .map(|(_, rest)| rest.lines().take_while(|l| l.starts_with("| `")).count());
    assert_eq!(curves, Some(3), "{page}");
    assert!(!page.contains("Not run yet"), "{page}");
}
