//! End-to-end tests of the `neonav` binary: each starts the real program as a user would.
//! The helpers are here; the tests are grouped by subject in the modules below.

use std::path::Path;
use std::process::{Command, Output};

fn neonav(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_neonav"))
        .args(args)
        .env("NEONAV_LOG", "warn")
        .output()
        .expect("the neonav binary runs")
}

fn ok(args: &[&str]) -> String {
    let out = neonav(args);
    assert!(
        out.status.success(),
        "neonav {args:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8 output")
}

fn as_refs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

fn fails(args: &[&str]) -> String {
    let out = neonav(args);
    assert!(!out.status.success(), "neonav {args:?} should fail");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// `neonav train` of the tiny preset on `data` into `out` for `steps` updates, then `extra`.
fn tiny_train<'a>(data: &'a str, out: &'a str, steps: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec![
        "train", "--data", data, "--out", out, "--preset", "tiny", "--steps", steps,
    ];
    args.extend_from_slice(extra);
    args
}

fn tiny(dir: &Path) {
    let d = dir.to_str().unwrap();
    ok(&[
        "scenes", "generate", "--out", d, "--preset", "tiny", "--train", "2", "--test", "1",
        "--tasks", "40",
    ]);
}

fn png_size(path: &Path) -> (u32, u32) {
    let img = image::open(path).expect("a readable PNG");
    (img.width(), img.height())
}

mod benches_and_calls;
mod experiments;
mod recipes;
mod scenes;
mod training;
