//! `undique render --mpi` under `mpirun` is the one-process render byte
//! for byte, for 2 and 3 ranks, and a failing rank ends the job with its
//! reason instead of leaving the others waiting.
//!
//! Needs a build with `--features mpi` and OpenMPI's `mpirun`; without
//! them the tests say so and pass, unless `UNDIQUE_REQUIRE_MPI=1` (set by
//! `.ci/run`, which installs OpenMPI and runs
//! `cargo test --release --features mpi --test mpi_render`).

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Whether the MPI tests can run here; panics when they must and cannot.
fn mpi_available() -> bool {
    let required = std::env::var("UNDIQUE_REQUIRE_MPI").is_ok_and(|v| v == "1");
    let mpirun = Command::new("mpirun").arg("--version").stdout(Stdio::null()).stderr(Stdio::null()).status().is_ok_and(|s| s.success());
    let why = if !cfg!(feature = "mpi") {
        "this test binary was built without `--features mpi`"
    } else if !mpirun {
        "`mpirun` is not installed (Debian: openmpi-bin)"
    } else {
        return true;
    };
    assert!(!required, "UNDIQUE_REQUIRE_MPI=1 but {why}");
    eprintln!("skipped: {why}");
    false
}

/// Runs `cmd` in `dir`, killed after `limit` (a hang is a failure).
fn run(dir: &Path, cmd: &mut Command, limit: Duration) -> Output {
    let mut child = cmd.current_dir(dir).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("start");
    let t0 = Instant::now();
    while child.try_wait().expect("wait").is_none() {
        if t0.elapsed() > limit {
            let _ = child.kill();
            let out = child.wait_with_output().expect("output");
            panic!("{cmd:?} still running after {limit:?} (hung?)\nstderr: {}", String::from_utf8_lossy(&out.stderr));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    child.wait_with_output().expect("output")
}

fn mpirun(ranks: u32, args: &[&str]) -> Command {
    let mut c = Command::new("mpirun");
    c.args(["--allow-run-as-root", "--oversubscribe", "-np", &ranks.to_string(), env!("CARGO_BIN_EXE_undique")]).args(args);
    c
}

fn undique(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_undique"));
    c.args(args);
    c
}

fn summary_less_wall_clock(dir: &Path) -> serde_json::Value {
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
    let m = v.as_object_mut().unwrap();
    m.remove("wall_s");
    m.remove("photons_per_s");
    m.remove("peak_rss_bytes");
    v
}

fn assert_same_outputs(a: &Path, b: &Path, what: &str) {
    for f in ["cube.npy", "image.png", "waveform.csv", "cube.json"] {
        assert!(std::fs::read(a.join(f)).unwrap() == std::fs::read(b.join(f)).unwrap(), "{what}: {f} differs from the one-process render");
    }
    assert_eq!(summary_less_wall_clock(a), summary_less_wall_clock(b), "{what}: summary.json");
}

fn ok(out: Output, what: &str) -> String {
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{what}: {}\nstdout: {stdout}\nstderr: {stderr}", out.status);
    stdout.into_owned()
}

#[test]
fn mpi_ranks_give_the_one_process_render_byte_for_byte() {
    if !mpi_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let limit = Duration::from_secs(300);
    // Semi-analytic (the default) on 2 ranks, direct on 3 (5 chunks: uneven shares), 5 ranks
    // (a reduction tree that is not a power of two), and 3 ranks for 2 chunks (one rank has none).
    for (ranks, mode, photons) in [(2, "semi-analytic", "20000"), (3, "direct", "20000"), (5, "semi-analytic", "20000"), (3, "direct", "5000")] {
        let one = format!("one-{mode}-{photons}");
        let many = format!("mpi{ranks}-{mode}-{photons}");
        let args = ["render", "-n", photons, "-t", "1", "--seed", "3", "--mode", mode];
        ok(run(d, undique(&args).args(["-o", &one]), limit), "one process");
        let stdout = ok(run(d, mpirun(ranks, &args).args(["--mpi", "-o", &many]), limit), "mpirun");
        assert!(stdout.contains(&format!("mpi:         {ranks} ranks")), "{stdout}");
        assert_same_outputs(&d.join(&one), &d.join(&many), &format!("{ranks} ranks, {mode}"));
        eprintln!("MPI {ranks} ranks, {mode}, {photons} photons: byte for byte the one-process render");
    }
}

#[test]
fn a_failing_rank_ends_the_job_with_its_reason() {
    if !mpi_available() {
        return;
    }
    // An error on a rank, a panic and a crash (SIGABRT): each ends the job, none hangs.
    for (fault, expect) in [("2", "MPI rank 2 of 3: injected failure"), ("1:panic", "injected panic"), ("2:crash", "")] {
        let dir = tempfile::tempdir().unwrap();
        let mut cmd = mpirun(3, &["render", "--mpi", "-n", "20000", "-t", "1", "-o", "never"]);
        // OpenMPI hands the launcher's environment on to ranks on this machine.
        cmd.env("UNDIQUE_MPI_FAULT_RANK", fault);
        let t0 = Instant::now();
        let out = run(dir.path(), &mut cmd, Duration::from_secs(120));
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{fault}: the job must fail: {stderr}");
        assert!(stderr.contains(expect), "{fault}: expected `{expect}` in {stderr}");
        assert!(!dir.path().join("never").exists(), "{fault}: rank 0 wrote outputs of an incomplete run");
        eprintln!("fault {fault}: the job ended in {:.1} s, {}", t0.elapsed().as_secs_f64(), out.status);
    }
    // A scene no rank can read: every rank joins the job first, then ends it with the reason.
    let dir = tempfile::tempdir().unwrap();
    let out = run(dir.path(), &mut mpirun(2, &["render", "no-such-scene.toml", "--mpi", "-n", "1000"]), Duration::from_secs(120));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("no-such-scene.toml"), "{stderr}");
}
