//! The validated, in-memory scene that the Monte Carlo engine consumes.
//!
//! Everything here is in SI units (metres, seconds, radians, joules) and has
//! already been checked by the scene-file layer (`scene::file`), so the
//! engine can trust it. The world frame is right-handed; world `z` is the
//! *range axis* of the paper: the propagation planes (aperture, obscurant
//! limits, target upper limit, background) are planes of constant `z`.

use glam::DVec3;
use serde::Serialize;

/// Speed of light in vacuum, m/s.
pub const C_VACUUM_M_PER_S: f64 = 299_792_458.0;

/// Maximum number of clouds in a scene (paper, section 2.1).
pub const MAX_CLOUDS: usize = 3;
/// Maximum number of solid targets in a scene (paper, section 2.1).
pub const MAX_TARGETS: usize = 20;

#[derive(Clone, Debug, Serialize)]
pub struct Scene {
    pub name: String,
    pub medium: Medium,
    pub sources: Vec<Source>,
    pub camera: Camera,
    pub clouds: Vec<Cloud>,
    pub targets: Vec<Target>,
    pub background: Background,
    pub time_bins: TimeBinning,
    /// How the semi-analytic mode samples histories (direct mode ignores it).
    pub variance_reduction: VarianceReduction,
    /// Hex digest of the canonical scene content (see `Scene::compute_hash`).
    pub hash: String,
}

/// Variance-reduction settings of the semi-analytic mode. Weights are
/// relative to the launch weight of a photon (pulse energy / photons).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct VarianceReduction {
    /// Which flights toward a surface are split into uncollided and collided branches.
    pub forced_collision: ForcedCollision,
    /// Russian roulette below this relative weight ...
    pub roulette_below: f64,
    /// ... and survivors carry this relative weight.
    pub survival_weight: f64,
    /// Photons heavier than this are split into equal copies.
    pub split_above: f64,
    /// Probability of drawing a new direction in the cone toward the receiver.
    pub receiver_bias: f64,
    /// Half-angle of that cone, rad.
    pub receiver_cone_half_angle_rad: f64,
    /// At each scattering, also estimate the light that reaches a surface
    /// point seen by the camera and is reflected into the aperture (the
    /// double local estimate), in place of the reflection estimate of
    /// photons that really fly from a scattering to such a point.
    pub surface_estimate: bool,
    /// Where to also estimate the light that reaches a scattering point
    /// seen by the camera and is scattered into the aperture (the volume
    /// estimate, drawn from the camera side).
    pub volume_estimate: VolumeEstimate,
    /// Draw the N photons' beam directions one per stratum of N equal
    /// strata of the direction space, instead of independently.
    pub stratified_emission: bool,
    /// Aperture points (stratified over the disk) for the local estimate
    /// at each volume-estimate point.
    pub volume_aperture_samples: u32,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VolumeEstimate {
    Off,
    /// From every surface reflection (light a target sends back through the fog).
    #[default]
    Reflections,
    /// From every reflection and every scattering.
    All,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ForcedCollision {
    Off,
    /// Only the flight from the source.
    First,
    /// Every flight toward a surface.
    #[default]
    All,
}

impl Default for VarianceReduction {
    fn default() -> Self {
        Self {
            forced_collision: ForcedCollision::All,
            roulette_below: 0.25,
            survival_weight: 1.0,
            split_above: 10.0,
            receiver_bias: 0.0,
            receiver_cone_half_angle_rad: 5f64.to_radians(),
            surface_estimate: true,
            volume_estimate: VolumeEstimate::Reflections,
            stratified_emission: true,
            volume_aperture_samples: 4,
        }
    }
}

impl VarianceReduction {
    /// Plain local estimate: no forced collisions, no biasing, no window.
    pub fn off() -> Self {
        Self { forced_collision: ForcedCollision::Off, roulette_below: 0.0, survival_weight: 0.0, split_above: f64::INFINITY, receiver_bias: 0.0, surface_estimate: false, volume_estimate: VolumeEstimate::Off, stratified_emission: false, volume_aperture_samples: 1, ..Self::default() }
    }
}

/// The propagating medium between scatterers (sets the speed of light).
#[derive(Clone, Debug, Serialize)]
pub struct Medium {
    /// "air", "water" or "custom".
    pub name: String,
    pub refractive_index: f64,
}

impl Medium {
    pub fn speed_m_per_s(&self) -> f64 {
        C_VACUUM_M_PER_S / self.refractive_index
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct Source {
    pub wavelength_m: f64,
    /// Total energy emitted by this source during the simulation, J.
    pub energy_j: f64,
    pub emitter: Emitter,
    pub pulse: PulseShape,
    /// Emission time of the pulse centre (Gaussian) or start (rectangular), s.
    pub delay_s: f64,
    /// Normalized Stokes vector [1, q, u, v] with q²+u²+v² ≤ 1.
    pub stokes: [f64; 4],
    /// Unit vector that defines Q > 0 (the electric field direction of
    /// fully Q-polarized light). Made perpendicular to each emitted direction.
    pub polarization_axis: DVec3,
}

#[derive(Clone, Debug, Serialize)]
pub enum Emitter {
    /// A laser beam from a small emitting disk.
    Beam {
        position: DVec3,
        direction: DVec3,
        /// Diameter of the emitting disk at `position`, m (0 = point source).
        diameter_m: f64,
        /// Full divergence angle, rad. Top-hat: edge of the cone.
        /// Gaussian: full angle at 1/e² of the peak intensity.
        divergence_rad: f64,
        profile: BeamProfile,
    },
    /// A flat emitting pattern for passive imaging; Lambertian emission
    /// into a cone of half-angle `emission_half_angle_rad` around `normal`.
    Pattern {
        center: DVec3,
        normal: DVec3,
        /// In-plane axis along which bars run across (pattern "x").
        axis_u: DVec3,
        size_m: f64,
        pattern: PatternKind,
        emission_half_angle_rad: f64,
    },
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub enum BeamProfile {
    TopHat,
    Gaussian,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub enum PatternKind {
    /// The whole square emits.
    Uniform,
    /// Bars of width `period_m / 2` along `axis_u`, bright then dark.
    Bars { period_m: f64 },
    /// A Siemens star with `spokes` bright sectors inside a disk of diameter `size_m`.
    Radial { spokes: u32 },
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub enum PulseShape {
    Gaussian { fwhm_s: f64 },
    Rectangular { width_s: f64 },
}

#[derive(Clone, Debug, Serialize)]
pub struct Camera {
    pub position: DVec3,
    /// Unit view direction (optical axis, pointing into the scene).
    pub forward: DVec3,
    /// Unit vector toward the top of the image, perpendicular to `forward`.
    pub up: DVec3,
    /// Unit vector toward the right of the image: `up × forward`.
    pub right: DVec3,
    pub aperture_diameter_m: f64,
    pub focal_length_m: f64,
    /// Object distance in focus, m; `f64::INFINITY` for focus at infinity.
    pub focus_distance_m: f64,
    /// Detector is `pixels × pixels`.
    pub pixels: usize,
    pub pixel_pitch_m: f64,
    pub analyzer: Analyzer,
    pub gate: Gate,
}

impl Camera {
    /// Lens-to-detector distance from the thin-lens equation 1/f = 1/s_o + 1/s_i.
    pub fn image_distance_m(&self) -> f64 {
        if self.focus_distance_m.is_infinite() {
            self.focal_length_m
        } else {
            1.0 / (1.0 / self.focal_length_m - 1.0 / self.focus_distance_m)
        }
    }

    /// Full field of view across the detector, rad.
    pub fn fov_rad(&self) -> f64 {
        2.0 * (0.5 * self.pixels as f64 * self.pixel_pitch_m / self.image_distance_m()).atan()
    }
}

/// The polarization optics in front of the detector: light passes the
/// retarder first, then the polarizer. Angles are measured from the camera's
/// `right` axis toward its `up` axis.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Analyzer {
    pub retarder: Option<Retarder>,
    pub polarizer: Option<Polarizer>,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Retarder {
    pub fast_axis_rad: f64,
    pub retardance_rad: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Polarizer {
    pub axis_rad: f64,
}

/// A detection gate: the detector integrates arrivals in [delay, delay + width).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Gate {
    pub delay_s: f64,
    pub width_s: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct Cloud {
    /// Range-axis limits (the obscurant-limit planes), `z_start_m < z_end_m`.
    pub z_start_m: f64,
    pub z_end_m: f64,
    pub profile: ExtinctionProfile,
    pub single_scattering_albedo: f64,
    pub phase: PhaseSpec,
}

/// Extinction coefficient inside a cloud as a polynomial in the depth
/// `s = z − z_start_m`: σ(s) = c0 + c1·s + c2·s², in m⁻¹.
/// Uniform has c1 = c2 = 0; linear has c2 = 0; parabolic is symmetric
/// about the cloud centre. σ ≥ 0 everywhere inside the cloud.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ExtinctionProfile {
    pub shape: ProfileShape,
    pub coeffs_per_m: [f64; 3],
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum ProfileShape {
    Uniform,
    Linear,
    Parabolic,
}

impl ExtinctionProfile {
    /// Uniform profile with extinction `sigma_per_m`.
    pub fn uniform(sigma_per_m: f64) -> Self {
        Self { shape: ProfileShape::Uniform, coeffs_per_m: [sigma_per_m, 0.0, 0.0] }
    }

    /// Linear profile from `start_per_m` at the cloud start to `end_per_m` at its end.
    pub fn linear(start_per_m: f64, end_per_m: f64, thickness_m: f64) -> Self {
        Self {
            shape: ProfileShape::Linear,
            coeffs_per_m: [start_per_m, (end_per_m - start_per_m) / thickness_m, 0.0],
        }
    }

    /// Parabolic profile: `edge_per_m` at both limits, `center_per_m` at the middle.
    pub fn parabolic(edge_per_m: f64, center_per_m: f64, thickness_m: f64) -> Self {
        // σ(s) = edge + (center − edge)·4·s·(L − s)/L²
        let k = 4.0 * (center_per_m - edge_per_m) / (thickness_m * thickness_m);
        Self {
            shape: ProfileShape::Parabolic,
            coeffs_per_m: [edge_per_m, k * thickness_m, -k],
        }
    }

    pub fn sigma_per_m(&self, depth_m: f64) -> f64 {
        let [c0, c1, c2] = self.coeffs_per_m;
        c0 + depth_m * (c1 + depth_m * c2)
    }

    /// Optical depth ∫₀ˢ σ(s′) ds′ along the range axis.
    pub fn optical_depth(&self, depth_m: f64) -> f64 {
        let [c0, c1, c2] = self.coeffs_per_m;
        let s = depth_m;
        s * (c0 + s * (0.5 * c1 + s * c2 / 3.0))
    }
}

/// Phase-function choice for a cloud. The optics module turns this into an
/// `optics::PhaseFunction` (`optics::phase::build`); new scatterers add
/// variants here and a constructor there, without touching the engine.
/// Every value is validated and in SI units; see `docs/phase-functions.md`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub enum PhaseSpec {
    Isotropic,
    HenyeyGreenstein { g: f64 },
    /// w·HG(g_forward) + (1 − w)·HG(g_backward), w = `forward_weight`.
    TwoTermHenyeyGreenstein { g_forward: f64, g_backward: f64, forward_weight: f64 },
    /// Rayleigh with the molecular depolarization factor ρ_n (0 for ideal dipoles).
    Rayleigh { depolarization: f64 },
    /// Fournier–Forand (Mobley et al. 2002 form): real particle index n
    /// relative to water and Junge slope μ, 3 < μ ≤ 5.
    FournierForand { particle_index: f64, junge_slope: f64 },
    /// Pure water after Morel (1974): 1 + 0.835 cos²θ, with its depolarization.
    PureWater,
    /// Mie spheres or randomly oriented spheroids with a size distribution.
    Particles(ParticleSpec),
    /// A phase matrix read from a CSV file (see `optics::tabulated`).
    Tabulated(TabulatedPhase),
}

/// Scatterers described by their microphysics. Radii are those of the
/// sphere (or of the sphere of equal volume, for spheroids).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ParticleSpec {
    pub shape: ParticleShape,
    pub distribution: SizeDistribution,
    /// Vacuum wavelength, m.
    pub wavelength_m: f64,
    /// Real refractive index of the host medium (the size parameter is
    /// 2π·n_medium·r/λ and the relative index m/n_medium).
    pub medium_index: f64,
    /// Complex refractive index of the particle, n + ik with k ≥ 0 (absolute).
    pub index_re: f64,
    pub index_im: f64,
    /// Where the index came from: "user" or the water table's citation.
    pub index_source: String,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub enum ParticleShape {
    Sphere,
    /// Randomly oriented spheroid of aspect ratio a/c (oblate above 1).
    Spheroid { aspect_ratio: f64 },
}

/// Number size distributions n(r), in metres. Each is normalized to one
/// particle; only its shape matters here.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub enum SizeDistribution {
    Monodisperse { radius_m: f64 },
    /// Gaussian in r, truncated at r > 0.
    Normal { mean_radius_m: f64, std_dev_m: f64 },
    /// ln r Gaussian: median r_g, geometric standard deviation σ_g > 1.
    LogNormal { median_radius_m: f64, sigma: f64 },
    /// Two log-normal modes with number weights that sum to 1.
    BiLogNormal { modes: [LogNormalMode; 2] },
    /// Hansen & Travis (1974) gamma: effective radius and variance (0 < b < ½).
    Gamma { effective_radius_m: f64, effective_variance: f64 },
    /// Deirmendjian (1969) modified gamma n ∝ r^α exp(−(α/γ)(r/r_c)^γ), mode r_c.
    ModifiedGamma { mode_radius_m: f64, alpha: f64, gamma: f64 },
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct LogNormalMode {
    pub weight: f64,
    pub median_radius_m: f64,
    pub sigma: f64,
}

/// A tabulated phase matrix: scattering angles (degrees, 0 to 180,
/// increasing) and, at each, [F11, F12, F22, F33, F34, F44] in any common
/// unit (normalized when the phase function is built).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TabulatedPhase {
    /// The CSV file as written in the scene (for messages).
    pub file: String,
    pub angles_deg: Vec<f64>,
    pub elements: Vec<[f64; 6]>,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub enum Brdf {
    /// Ideal diffuse reflector; fully depolarizes.
    Lambertian,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Surface {
    pub albedo: f64,
    pub brdf: Brdf,
}

/// The infinite background plane `z = z_m`, facing the camera (normal −z).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Background {
    pub z_m: f64,
    pub surface: Surface,
}

/// One solid target resting on the background plane. Patterns are expanded
/// into several primitives that share the target's surface.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Target {
    pub name: String,
    pub primitives: Vec<Primitive>,
    pub surface: Surface,
}

/// Primitives stand on the background plane and rise toward the camera
/// (toward −z) by `height_m`; their axes are parallel to the range axis.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub enum Primitive {
    Cylinder { center_x_m: f64, center_y_m: f64, radius_m: f64, height_m: f64 },
    /// Rectangular box, rotated by `yaw_rad` about the range axis.
    Box { center_x_m: f64, center_y_m: f64, size_x_m: f64, size_y_m: f64, height_m: f64, yaw_rad: f64 },
}

impl Primitive {
    pub fn height_m(&self) -> f64 {
        match *self {
            Primitive::Cylinder { height_m, .. } | Primitive::Box { height_m, .. } => height_m,
        }
    }
}

/// Time binning of the output cube and waveform. Time 0 is the emission
/// time reference of the sources (their `delay_s` is measured from it).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct TimeBinning {
    pub start_s: f64,
    pub bin_width_s: f64,
    pub bins: usize,
}

impl TimeBinning {
    pub fn end_s(&self) -> f64 {
        self.start_s + self.bin_width_s * self.bins as f64
    }

    /// The bin holding arrival time `t_s`, if inside the span.
    #[inline]
    pub fn bin_of(&self, t_s: f64) -> Option<usize> {
        let x = (t_s - self.start_s) / self.bin_width_s;
        if x >= 0.0 && x < self.bins as f64 {
            Some(x as usize)
        } else {
            None
        }
    }

    pub fn bin_center_s(&self, bin: usize) -> f64 {
        self.start_s + (bin as f64 + 0.5) * self.bin_width_s
    }
}

impl Scene {
    /// Latest time of interest: photons older than this are dropped.
    pub fn max_time_s(&self) -> f64 {
        self.time_bins.end_s()
    }

    /// z of the target upper-limit plane (the top of the highest target), or
    /// the background plane when there are no targets.
    pub fn target_upper_limit_z_m(&self) -> f64 {
        self.targets
            .iter()
            .flat_map(|t| t.primitives.iter())
            .map(|p| self.background.z_m - p.height_m())
            .fold(self.background.z_m, f64::min)
    }

    /// Stable digest of the scene content (FNV-1a 64 over its JSON form),
    /// used to key caches and stamp outputs.
    pub fn compute_hash(&self) -> String {
        let mut copy = self.clone();
        copy.hash = String::new();
        let json = serde_json::to_string(&copy).expect("scene serializes");
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for b in json.bytes() {
            h ^= b as u64;
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
        format!("{h:016x}")
    }
}
