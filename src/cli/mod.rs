//! The `undique` subcommands beyond `render` and `bench`, one file each:
//! the optics tools (`mie`, `phase`), the lidar multiple-scattering case,
//! the variance-reduction figure of merit (`bench --fom`), the emulated
//! camera (`serve`), the link benchmarks (`bench-link`, over a pty,
//! paced lines, CAN, USB and GigE Vision), the time estimate of large
//! renders (`run_size`), and renders split into shards or MPI ranks
//! (`shard`, `mpi`) and libraries of scenes rendered that way (`library`).

pub mod bench_baud;
pub mod bench_can;
pub mod bench_gige;
pub mod bench_usb;
pub mod fom;
pub mod library;
pub mod mpi;
pub mod multiscatter;
pub mod optics;
pub mod progress;
pub mod run_size;
pub mod scaling;
pub mod serve;
pub mod shard;
