//! `undique render --mpi`: one render shared by the ranks of an MPI job.
//!
//! Rank r runs every R-th chunk from chunk r (costly and cheap parts of a
//! run spread alike); the ranks' integer sums are added up along a
//! binomial tree (⌈log₂ R⌉ steps; each receiver checks that the sender
//! rendered the same run), exactly, so in any order: the result is
//! bit-identical to one process. Rank 0 writes the outputs. Only rank 0 shows progress. A rank that fails aborts the whole
//! job with its reason (MPI_Abort), and a panic does the same through a
//! panic hook, so that no rank waits forever for a dead one.
//!
//! Built only with `--features mpi` (the `mpi` crate on the system's MPI,
//! OpenMPI from Debian's packages in CI); the default build answers
//! `--mpi` with how to get it.

use std::path::Path;
use undique::engine::{self, RenderOptions};

#[cfg(not(feature = "mpi"))]
pub fn render_mpi(_: Option<&Path>, _: &RenderOptions, _: engine::Mode, _: Option<&Path>, _: bool) -> Result<(), crate::CliError> {
    Err(crate::CliError::Unsupported(
        "this undique was built without MPI: build it with `cargo build --release --features mpi` \
         (needs an MPI library and its compiler wrapper, e.g. Debian's openmpi-bin and libopenmpi-dev, and libclang-dev), \
         or split the run with `render --shard K/N` and `undique merge`"
            .into(),
    ))
}

#[cfg(feature = "mpi")]
pub use with_mpi::render_mpi;

#[cfg(feature = "mpi")]
mod with_mpi {
    use super::*;
    use crate::cli::shard::{header_for, load_scene_source, Shard};
    use mpi::Threading;
    use mpi::traits::*;
    use std::time::Instant;
    use undique::engine::runner::{render_part, ChunkSet};
    use undique::output::partial::{encode_sums, PartialHeader};

    /// Largest piece of one message: MPI counts are 32-bit.
    const PIECE_BYTES: usize = 1 << 30;
    /// Exit code of a job aborted by a failing rank.
    const ABORT_CODE: i32 = 3;

    /// Sends `bytes` to `dest` as a length, then pieces of at most a GiB.
    fn send_bytes<D: Destination>(dest: &D, bytes: &[u8]) {
        dest.send(&(bytes.len() as u64));
        for piece in bytes.chunks(PIECE_BYTES) {
            dest.send(piece);
        }
    }

    fn receive_bytes<S: Source>(src: &S) -> Vec<u8> {
        let (len, _) = src.receive::<u64>();
        let mut out = Vec::with_capacity(len as usize);
        while (out.len() as u64) < len {
            let (piece, _) = src.receive_vec::<u8>();
            out.extend_from_slice(&piece);
        }
        out
    }

    /// Ends the whole job with `message`, from any rank.
    fn fail(world: &mpi::topology::SimpleCommunicator, message: &str) -> ! {
        eprintln!("error: MPI rank {} of {}: {message}; aborting the job", world.rank(), world.size());
        world.abort(ABORT_CODE)
    }

    /// Puts the default panic hook back (before MPI_Finalize: an abort after
    /// it would be an error), on every way out.
    struct HookGuard;

    impl Drop for HookGuard {
        fn drop(&mut self) {
            let _ = std::panic::take_hook();
        }
    }

    pub fn render_mpi(
        scene_file: Option<&Path>,
        opts: &RenderOptions,
        mode: engine::Mode,
        out: Option<&Path>,
        quiet: bool,
    ) -> Result<(), crate::CliError> {
        let t0 = Instant::now();
        // Worker threads may panic, and the panic hook then aborts from them.
        let Some((universe, _)) = mpi::initialize_with_threading(Threading::Multiple) else {
            return Err(crate::CliError::Unsupported("MPI was already initialized in this process".into()));
        };
        // A panic would unwind into MPI_Finalize and wait there for the
        // others forever: abort the job instead.
        let default_hook = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            default_hook(info);
            mpi::topology::SimpleCommunicator::world().abort(ABORT_CODE);
        }));
        let _restore_hook = HookGuard;
        let world = universe.world();
        let (rank, size) = (world.rank() as u64, world.size() as u64);
        // Every rank reads the scene after joining the job, so that one that
        // cannot ends the job instead of leaving the others waiting in MPI_Init.
        let source = match load_scene_source(scene_file, rank != 0) {
            Ok(s) => s,
            Err(e) => fail(&world, &e.to_string()),
        };
        let set = ChunkSet::strided(opts.photons, rank, size);
        let scene = &source.scene;
        let total = opts.photons;
        let rendered = if rank == 0 {
            eprintln!("mpi: {size} ranks, {} chunks of the run each (about)", ChunkSet::all(total).end.div_ceil(size));
            let mine = set.photons(total).max(1);
            // Rank 0's share, scaled to the whole run: progress is shown once.
            crate::cli::progress::with_progress(total, quiet, |progress| {
                let scaled = |done: u64, _: u64| progress((done as u128 * total as u128 / mine as u128) as u64, total);
                render_part(scene, opts, mode, set, &mut [], Some(&scaled))
            })
        } else {
            render_part(scene, opts, mode, set, &mut [], None)
        };
        let (sums, threads) = match rendered {
            Ok(x) => x,
            Err(e) => fail(&world, &format!("render failed: {e}")),
        };
        // Fault injection for the tests of a failing rank (tests/mpi_render.rs):
        // `R` fails with an error, `R:panic` panics, `R:crash` aborts the process.
        if let Ok(fault) = std::env::var("UNDIQUE_MPI_FAULT_RANK") {
            let (r, how) = fault.split_once(':').unwrap_or((fault.as_str(), "error"));
            if r.trim().parse::<u64>().ok() == Some(rank) {
                match how {
                    "panic" => panic!("injected panic (UNDIQUE_MPI_FAULT_RANK)"),
                    "crash" => std::process::abort(),
                    _ => fail(&world, "injected failure (UNDIQUE_MPI_FAULT_RANK)"),
                }
            }
        }
        // Binomial-tree reduction: at step 2^k, ranks with bit k set send
        // their subtree's sums to rank − 2^k and are done; rank 0 ends with
        // everything after ⌈log₂ R⌉ steps (the sums are exact, so the
        // order of the additions does not matter).
        // What this rank rendered, to check the others' against.
        let mine = header_for(&source, opts, mode, Shard { index: rank, count: size }, set, &sums, threads, 0.0);
        let mut total_sums = sums;
        let mut most_threads = threads;
        let mut step = 1u64;
        while step < size {
            if rank % (2 * step) == step {
                let header = header_for(&source, opts, mode, Shard { index: rank, count: size }, set, &total_sums, most_threads, t0.elapsed().as_secs_f64());
                let parent = world.process_at_rank((rank - step) as i32);
                send_bytes(&parent, &serde_json::to_vec(&header).expect("header serializes"));
                let mut body = Vec::new();
                encode_sums(&total_sums, &mut body);
                send_bytes(&parent, &body);
                let _ = std::panic::take_hook();
                drop(universe);
                return Ok(());
            }
            let child = rank + step;
            if child < size {
                let from = world.process_at_rank(child as i32);
                let theirs: PartialHeader = match serde_json::from_slice(&receive_bytes(&from)) {
                    Ok(h) => h,
                    Err(e) => fail(&world, &format!("rank {child} sent an unreadable header: {e}")),
                };
                if let Err(e) = mine.check_same_run(&theirs) {
                    fail(&world, &format!("rank {child} rendered another run: {e}"));
                }
                let part = match theirs.sums_from_body(&receive_bytes(&from)) {
                    Ok(p) => p,
                    Err(e) => fail(&world, &format!("rank {child} sent unreadable sums: {e}")),
                };
                if let Err(e) = total_sums.merge(&part) {
                    fail(&world, &format!("rank {child}: {e}"));
                }
                most_threads = most_threads.max(theirs.threads);
            }
            step *= 2;
        }
        if total_sums.photons != total {
            fail(&world, &format!("the ranks rendered {} photons of {total}", total_sums.photons));
        }
        let result = total_sums.to_result(scene, mode.name(), opts.seed, most_threads, t0.elapsed().as_secs_f64());
        let out_dir = out.map(Path::to_path_buf).unwrap_or_else(|| Path::new("out").join(crate::sanitize_name(&scene.name)));
        let written = undique::output::write_outputs(&out_dir, scene, &result);
        let _ = std::panic::take_hook();
        drop(universe);
        let written = written?;
        println!("mpi:         {size} ranks");
        crate::print_report(&written.dir, &result);
        Ok(())
    }
}
