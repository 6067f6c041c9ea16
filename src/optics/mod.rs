//! Optics of the medium and the receiver: Stokes algebra, phase functions
//! and the scatterers behind them (paper, section 2.1).
//!
//! `phase` holds the interface the engine uses and `build`; `table` the
//! tabulated phase matrix with its exact sampler and cumulative look-up
//! table; `mie`, `spheroid`, `distribution`, `greek` and `water_index` the
//! particle optics (scatrs Lorenz–Mie and T-matrix); `two_term_hg`,
//! `fournier_forand`, `pure_water` and `tabulated` the other scatterers.

pub mod distribution;
pub mod fournier_forand;
pub mod greek;
pub mod mie;
pub mod phase;
pub mod pure_water;
pub mod sampling;
pub mod spheroid;
pub mod stokes;
pub mod table;
pub mod tabulated;
pub mod two_term_hg;
pub mod water_index;
