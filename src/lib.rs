//! Undique: a hardware-in-the-loop flash-ladar emulator backed by a polarized
//! Monte Carlo photon simulator (Roy et al., EPJ Web of Conferences 2016).
//!
//! Data flows one way: a [`scene`] goes into the Monte Carlo [`engine`],
//! which produces a time- and polarization-resolved image cube
//! ([`engine::RenderResult`]); [`output`] writes it to disk.

pub mod engine;
pub mod multiscatter;
pub mod numbers;
pub mod optics;
pub mod output;
pub mod scene;
pub mod sensor;
pub mod protocol;
pub mod link;
pub mod server;
pub mod client;
