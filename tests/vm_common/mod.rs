//! Shared by the real-kernel VM tests (`tests/vm_linux.rs`, `tests/vm_usb.rs`):
//! the skip check, paths, and the rig serving the embedded default scene
//! beside its reference sensor, whose `render_frame` the served frames must
//! equal byte for byte.
#![allow(dead_code)]

use std::path::Path;
use std::time::Duration;
use undique::client::ReceivedFrame;
use undique::engine::{render, RenderOptions};
use undique::scene::{default_scene, Analyzer};
use undique::sensor::{DetectorConfig, GateSpec, PixelFormat, Sensor};
use undique::server::rig::spec::{self, LinkSpec};
use undique::server::rig::{Rig, RigConfig};
use undique::server::{FrameSource, SensorSource, ServerConfig};

/// Few photons: the scene renders quickly under TCG emulation.
pub const PHOTONS: u64 = 20_000;

/// True inside the VM (`UNDIQUE_VM=1`); else says why the test is skipped.
pub fn in_vm(step: &str) -> bool {
    if std::env::var("UNDIQUE_VM").as_deref() == Ok("1") {
        return true;
    }
    eprintln!("skipped: needs the VM (tools/vm-test tests/vm/guest.sh {step} sets UNDIQUE_VM=1)");
    false
}

pub fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

pub fn python() -> String {
    std::env::var("PYTHON").unwrap_or_else(|_| "python3".into())
}

/// The reference sensor of the served one (same scene, render, detector).
pub struct Reference {
    sensor: Sensor,
    analyzer: Analyzer,
    buf: Vec<u8>,
}

impl Reference {
    pub fn render(&mut self, gate: &GateSpec, frame_id: u64) -> &[u8] {
        self.buf.resize(self.sensor.payload_len(PixelFormat::Mono16), 0);
        self.sensor.render_frame(gate, &self.analyzer, frame_id, PixelFormat::Mono16, &mut self.buf).unwrap();
        &self.buf
    }

    /// Renders the next frames over `roi` (the device's region of interest).
    pub fn set_roi(&mut self, roi: undique::sensor::Roi) {
        self.sensor.set_roi(roi).unwrap();
    }

    pub fn check(&mut self, f: &ReceivedFrame, what: &str) {
        let h = &f.header;
        let want = self.render(&h.gate, h.frame_id);
        assert!(f.data == want, "{what}: frame {} (gate {:?}) differs from Sensor::render_frame", h.frame_id, h.gate);
    }
}

/// A rig serving the default scene at `pixels` × `pixels` (same field of
/// view) on `links`, its reference, and what opening the links printed
/// (`pty: /dev/pts/3`, `can: vcan0`, ...).
pub fn build_rig(pixels: usize, links: &[&str], heartbeat: Duration) -> (Rig, Reference, Vec<String>) {
    let mut scene = default_scene();
    if scene.camera.pixels != pixels {
        scene.camera.pixel_pitch_m *= scene.camera.pixels as f64 / pixels as f64;
        scene.camera.pixels = pixels;
    }
    let result = render(&scene, &RenderOptions { photons: PHOTONS, seed: 7, threads: None }, None).unwrap();
    let detector = DetectorConfig { noise: false, ..DetectorConfig::default() };
    let reference = Reference { sensor: Sensor::new(&scene, &result, detector.clone()), analyzer: scene.camera.analyzer, buf: Vec::new() };
    let served: Vec<Box<dyn FrameSource>> = vec![Box::new(SensorSource::new(&scene, Sensor::new(&scene, &result, detector)))];
    let cfg = RigConfig { server: ServerConfig::default(), heartbeat };
    let send_timeout = cfg.server.send_timeout;
    let mut rig = Rig::new(served, cfg).unwrap();
    let mut announced = Vec::new();
    for l in links {
        let spec = LinkSpec::parse(l).unwrap();
        let opened = spec::open(&mut rig, &spec, send_timeout).unwrap_or_else(|e| panic!("open {l}: {e}"));
        announced.extend(opened.announce);
    }
    (rig, reference, announced)
}
