//! The rig with a USB bulk link on the mock twin (protocols/ugcp.md
//! section 12), the client through `UsbStream`: frames bit-identical to
//! the source at full and high speed for a payload that is an exact
//! multiple of both packet sizes, and with chunks whose transfers are
//! (so that each needs its ZLP); a stall and an unplug mid-acquisition
//! are counted and survived; malformed and oversize transfers are counted.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use undique::client::usb::UsbStream;
use undique::client::Client;
use undique::link::usb::mock::{pair, MockUsbDevice, MockUsbHost};
use undique::link::usb::{BulkHost, Direction, FULL_SPEED_PACKET, HIGH_SPEED_PACKET};
use undique::sensor::{GateSpec, PixelFormat};
use undique::server::rig::spec::add_usb;
use undique::server::rig::{Rig, RigConfig, RigStats, Roles};
use undique::server::{FrameSource, ServerConfig, TestPattern};

/// 64 × 32 Mono16: 4096 bytes, 8 × 512 and 64 × 64.
const W: usize = 64;
const H: usize = 32;

struct Bench {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<RigStats>>,
}

impl Bench {
    fn finish(mut self) -> RigStats {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().unwrap().join().unwrap()
    }
}

fn setup(mps: usize) -> (Client<UsbStream<MockUsbHost>>, MockUsbDevice, Bench) {
    setup_chunked(mps, None)
}

fn setup_chunked(mps: usize, chunk_bytes: Option<usize>) -> (Client<UsbStream<MockUsbHost>>, MockUsbDevice, Bench) {
    let sources: Vec<Box<dyn FrameSource>> = vec![Box::new(TestPattern::new(W, H))];
    let mut rig = Rig::new(sources, RigConfig { server: ServerConfig::default(), heartbeat: Duration::from_millis(50) }).unwrap();
    let (dev, host) = pair(mps);
    let roles = Roles::CONTROL | Roles::FRAMES | Roles::STATUS;
    add_usb(&mut rig, "usb:mock", roles, Box::new(dev.clone()), Duration::from_millis(100), chunk_bytes).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let thread = std::thread::spawn(move || {
        while !flag.load(Ordering::Relaxed) {
            rig.step(Duration::from_millis(5));
        }
        rig.stats()
    });
    let mut client = Client::new(UsbStream::new(host));
    client.timeout = Duration::from_secs(3);
    (client, dev, Bench { stop, thread: Some(thread) })
}

fn expected(gate: &GateSpec) -> Vec<u8> {
    let mut p = TestPattern::new(W, H);
    let mut out = vec![0u8; p.payload_len(PixelFormat::Mono16)];
    p.render_frame(gate, &Default::default(), 0, PixelFormat::Mono16, &mut out).unwrap();
    out
}

fn gate(i: u64) -> GateSpec {
    GateSpec { delay_ps: 1000 + 500 * i, width_ps: 2000, rise_ps: 0, fall_ps: 0 }
}

fn arm(c: &mut Client<UsbStream<MockUsbHost>>, readout_us: &str) {
    c.arm_triggered("Mono16").unwrap();
    c.set("ExposureTime", "0").unwrap();
    c.set("UndReadoutTime", readout_us).unwrap();
}

/// With `chunk_bytes` 4070 a full FrameChunk is a 4096-byte transfer, an
/// exact multiple of both packet sizes: each needs its ZLP.
const ZLP_CHUNK: usize = 4096 - undique::link::usb::CHUNK_OVERHEAD;

#[test]
fn usb_frames_are_bit_identical_at_both_speeds() {
    for (mps, chunk) in [(FULL_SPEED_PACKET, None), (HIGH_SPEED_PACKET, None), (FULL_SPEED_PACKET, Some(ZLP_CHUNK)), (HIGH_SPEED_PACKET, Some(ZLP_CHUNK))] {
        let (mut c, dev, bench) = setup_chunked(mps, chunk);
        let id = c.identify().unwrap();
        assert_eq!((id.width as usize, id.height as usize), (W, H));
        arm(&mut c, "0");
        for i in 0..4 {
            let f = c.trigger_and_wait(i as u32, gate(i), Duration::from_secs(3)).unwrap();
            assert_eq!(f.data.len() % 512, 0);
            assert!(f.data == expected(&gate(i)), "frame {i} at {mps}");
            c.recycle(f);
        }
        let s = bench.finish();
        assert_eq!((s.device.frames_sent, s.device.frames_dropped), (4, 0), "{s:#?}");
        assert_eq!(s.links[0].rx.frames_dropped, 0);
        assert!(dev.stats().packets > 0);
        if chunk.is_some() {
            // One full chunk per frame: its transfer ended with a ZLP.
            assert!(dev.stats().zlps >= 4, "{mps}: {:?}", dev.stats());
        }
        assert_eq!(c.stats().frames_incomplete, 0);
        assert_eq!(c.stats().rx.frames_dropped, 0);
    }
}

#[test]
fn stall_and_unplug_mid_acquisition_are_counted_and_survived() {
    let (mut c, dev, bench) = setup(HIGH_SPEED_PACKET);
    // 200 ms readout: the frame is due after the stall or unplug below.
    arm(&mut c, "200000");
    c.trigger(1, gate(1)).unwrap();
    dev.stall(Direction::In);
    // The halt stays until the host reads and clears it: the frame falls
    // due meanwhile.
    std::thread::sleep(Duration::from_millis(400));
    let lost = c.recv_frame(Duration::from_millis(600));
    assert!(lost.is_err(), "the stalled frame cannot arrive");
    assert!(c.stream_mut().stats().stalls >= 1, "{:?}", c.stream_mut().stats());
    let f = c.trigger_and_wait(2, gate(2), Duration::from_secs(3)).unwrap();
    assert!(f.data == expected(&gate(2)));

    c.trigger(3, gate(3)).unwrap();
    // The trigger is taken; the cable goes before its frame is due.
    std::thread::sleep(Duration::from_millis(60));
    dev.disconnect();
    std::thread::sleep(Duration::from_millis(400));
    dev.reconnect();
    // The next request reopens the device by itself.
    let id = c.identify().unwrap();
    assert_eq!(id.width as usize, W);
    let us = c.stream_mut().stats();
    assert_eq!((us.disconnects, us.reconnects), (1, 1), "{us:?}");
    assert_eq!(c.stream_mut().host_mut().reopens, 1);
    let f = c.trigger_and_wait(4, gate(4), Duration::from_secs(3)).unwrap();
    assert!(f.data == expected(&gate(4)));
    let s = bench.finish();
    assert_eq!(s.device.frames_dropped, 2, "the stalled and the unplugged frame: {s:#?}");
    assert_eq!(s.device.frames_sent, 2);
    assert!(s.links[0].up && s.links[0].send_errors >= 2, "{s:#?}");
}

#[test]
fn malformed_and_oversize_transfers_are_counted_drops() {
    let (mut c, dev, bench) = setup(FULL_SPEED_PACKET);
    c.identify().unwrap();
    let host = c.stream_mut().host_mut();
    let t = Duration::from_millis(100);
    host.write_transfer(&[0xAB; 5000], t).unwrap(); // oversize
    host.write_transfer(&[1, 2, 3], t).unwrap(); // truncated
    host.write_transfer(&[0x55; 64], t).unwrap(); // CRC error, exact multiple (ZLP)
    wait_drops(&mut c, 3);
    // A stall drops what is queued, so the partial transfer goes alone.
    let host = c.stream_mut().host_mut();
    host.write_partial(&[9; 300], t).unwrap(); // cut short by the stall below
    dev.stall(Direction::Out);
    host.clear_halt(Direction::Out).unwrap();
    // The rig goes on serving.
    let id = c.identify().unwrap();
    assert_eq!(id.width as usize, W);
    wait_drops(&mut c, 4);
    let s = bench.finish();
    let r = s.links[0].rx;
    assert_eq!((r.oversized, r.truncated, r.crc_errors), (1, 2, 1), "{r:?}");
}

fn wait_drops(c: &mut Client<UsbStream<MockUsbHost>>, n: i64) {
    let deadline = Instant::now() + Duration::from_secs(2);
    loop {
        let v = c.get("UndRxFramesDropped").unwrap();
        if v.as_i64() == Some(n) {
            return;
        }
        assert!(Instant::now() < deadline, "drops: {v:?}, want {n}");
        std::thread::sleep(Duration::from_millis(20));
    }
}
