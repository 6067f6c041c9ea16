#!/usr/bin/env python3
"""Third-party UGCP client over USB bulk (pyusb + libusb), written from protocols/ugcp.md only
(sections 3.1, 5, 7 and 12): it uses no project code.

Opens VID:PID (and serial) , takes the bulk endpoints from the vendor interface's descriptor
(12.1), sends one UGCP frame per bulk OUT transfer without COBS (12.2), and reads one frame per
bulk IN transfer into a 4608-byte buffer. Sequence: Identify, ReadFeature Width, WriteFeature
PixelFormat=Mono16 / AcquisitionMode=Continuous / TriggerMode=On / ExposureTime / UndReadoutTime,
Execute AcquisitionStart, then Trigger(s), each answered by a FrameHeader and FrameChunks that
are put together and checked (payload_len = width*height*2, offsets, chunk_len). The payload of
the last frame is written to --out; the last line printed is a JSON summary. Exits 1 on failure.
"""
import argparse
import json
import struct
import sys
import time

import usb.core
import usb.util

_T = []
for _i in range(256):
    _c = _i
    for _ in range(8):
        _c = (_c >> 1) ^ 0x82F63B78 if _c & 1 else _c >> 1
    _T.append(_c)


def crc32c(data):
    c = 0xFFFFFFFF
    for b in data:
        c = _T[(c ^ b) & 0xFF] ^ (c >> 8)
    return c ^ 0xFFFFFFFF


assert crc32c(b"123456789") == 0xE3069283
NO_REF = 0xFFFFFFFF
IDENTIFY, READ_FEATURE, WRITE_FEATURE, EXECUTE, TRIGGER = 0x01, 0x02, 0x03, 0x04, 0x05
IDENTIFY_REPLY, FEATURE_VALUE, WRITE_ACK, EXECUTE_ACK = 0x81, 0x82, 0x83, 0x84
FRAME_HEADER, FRAME_CHUNK, EVENT, ERROR = 0x90, 0x91, 0xA0, 0xFF
WIDTH, PIXEL_FORMAT, ACQ_MODE, ACQ_START, TRIGGER_MODE, EXPOSURE, READOUT = (
    0x0010, 0x0012, 0x0020, 0x0021, 0x0031, 0x0040, 0x0104)
MONO16 = 0x01100007


class Fail(Exception):
    pass


def frame(mtype, seq, payload=b""):
    head = struct.pack("<BBII", 1, mtype, seq, NO_REF) + payload
    return head + struct.pack("<I", crc32c(head))


def unframe(t):
    t = bytes(t)
    if len(t) < 14 or len(t) > 4366:
        raise Fail("transfer of %d bytes is no UGCP frame" % len(t))
    if crc32c(t[:-4]) != struct.unpack_from("<I", t, len(t) - 4)[0]:
        raise Fail("CRC mismatch in a %d-byte transfer" % len(t))
    ver, mtype, seq, ref = struct.unpack_from("<BBII", t, 0)
    return mtype, ref, t[10:-4]


class Dev:
    def __init__(self, vid, pid, serial, timeout_s):
        deadline = time.time() + timeout_s
        self.dev = None
        while self.dev is None:
            for d in usb.core.find(find_all=True, idVendor=vid, idProduct=pid):
                if serial is None or usb.util.get_string(d, d.iSerialNumber) == serial:
                    self.dev = d
                    break
            if self.dev is None:
                if time.time() > deadline:
                    raise Fail("no device %04x:%04x" % (vid, pid))
                time.sleep(0.2)
        cfg = self.dev.get_active_configuration()
        intf = usb.util.find_descriptor(cfg, bInterfaceClass=0xFF)
        if intf is None:
            raise Fail("no vendor interface")
        if self.dev.is_kernel_driver_active(intf.bInterfaceNumber):
            self.dev.detach_kernel_driver(intf.bInterfaceNumber)
        usb.util.claim_interface(self.dev, intf.bInterfaceNumber)
        d = usb.util.endpoint_direction
        self.ep_in = usb.util.find_descriptor(intf, custom_match=lambda e: d(e.bEndpointAddress) == usb.util.ENDPOINT_IN)
        self.ep_out = usb.util.find_descriptor(intf, custom_match=lambda e: d(e.bEndpointAddress) == usb.util.ENDPOINT_OUT)
        self.mps = self.ep_in.wMaxPacketSize
        self.seq = 0
        self.timeout_ms = int(timeout_s * 1000)
        self.transfers_in = 0
        self.exact_multiples_in = 0  # transfers that ended with the device's ZLP

    def send(self, mtype, payload=b""):
        seq = self.seq
        self.seq += 1
        t = frame(mtype, seq, payload)
        self.ep_out.write(t, self.timeout_ms)
        if len(t) % self.ep_out.wMaxPacketSize == 0:
            self.ep_out.write(b"", self.timeout_ms)  # the ZLP of 12.2
        return seq

    def recv(self):
        t = self.ep_in.read(4608, self.timeout_ms)
        self.transfers_in += 1
        if len(t) % self.mps == 0:
            self.exact_multiples_in += 1
        return unframe(t)

    def request(self, mtype, payload, want):
        seq = self.send(mtype, payload)
        while True:
            rtype, ref, p = self.recv()
            if ref != seq:
                continue  # events, frames
            if rtype == ERROR:
                code, feat, n = struct.unpack_from("<HHB", p)
                raise Fail("Error 0x%04x (feature 0x%04x): %s" % (code, feat, p[5:5 + n].decode()))
            if rtype != want:
                raise Fail("reply type 0x%02x, wanted 0x%02x" % (rtype, want))
            return p

    def write(self, fid, tag, fmt, v):
        return self.request(WRITE_FEATURE, struct.pack("<HB" + fmt, fid, tag, v), WRITE_ACK)


def str8s(p, pos, n):
    out = []
    for _ in range(n):
        k = p[pos]
        out.append(p[pos + 1:pos + 1 + k].decode())
        pos += 1 + k
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--vid", type=lambda s: int(s, 16), default=0x1D6B)
    ap.add_argument("--pid", type=lambda s: int(s, 16), default=0x0105)
    ap.add_argument("--serial")
    ap.add_argument("--delay-ps", type=int, default=5000)
    ap.add_argument("--width-ps", type=int, default=3000)
    ap.add_argument("--triggers", type=int, default=1)
    ap.add_argument("--timeout", type=float, default=30.0)
    ap.add_argument("--out", help="write the last frame's payload here")
    a = ap.parse_args()
    dev = Dev(a.vid, a.pid, a.serial, a.timeout)
    p = dev.request(IDENTIFY, b"", IDENTIFY_REPLY)
    vmaj, vmin, digest, w, h, scenes = struct.unpack_from("<BBIHHH", p)
    vendor, model, serial, fw = str8s(p, 12, 4)
    p = dev.request(READ_FEATURE, struct.pack("<H", WIDTH), FEATURE_VALUE)
    fid, tag, width = struct.unpack_from("<HBq", p)
    if (fid, tag, width) != (WIDTH, 1, w):
        raise Fail("ReadFeature Width: %r, Identify says %d" % ((fid, tag, width), w))
    dev.write(PIXEL_FORMAT, 4, "I", MONO16)
    dev.write(ACQ_MODE, 4, "I", 2)
    dev.write(TRIGGER_MODE, 4, "I", 1)
    dev.write(EXPOSURE, 2, "d", 5.0)
    dev.write(READOUT, 2, "d", 5.0)
    dev.request(EXECUTE, struct.pack("<H", ACQ_START), EXECUTE_ACK)
    frames = []
    for i in range(a.triggers):
        gate_id = 700 + i
        dev.send(TRIGGER, struct.pack("<IQQII", gate_id, a.delay_ps, a.width_ps, 0, 0))
        hdr, data, chunks = None, bytearray(), 0
        while hdr is None or len(data) < hdr["payload_len"]:
            rtype, ref, p = dev.recv()
            if rtype == ERROR:
                raise Fail("Error after Trigger: %s" % p.hex())
            if rtype == FRAME_HEADER:
                f = struct.unpack_from("<QIQQIIQQIHHIHHH", p)
                hdr = dict(zip(("frame_id", "gate_id", "delay_ps", "width_ps", "rise_ps", "fall_ps",
                                "timestamp_ns", "exposure_ns", "pixel_format", "width", "height",
                                "payload_len", "chunk_len", "scene", "flags"), f))
                data = bytearray()
            elif rtype == FRAME_CHUNK and hdr is not None:
                fid_, off = struct.unpack_from("<QI", p)
                if fid_ != hdr["frame_id"] or off != len(data):
                    raise Fail("chunk of frame %d at %d, expected %d at %d" % (fid_, off, hdr["frame_id"], len(data)))
                piece = p[12:]
                if off + len(piece) < hdr["payload_len"] and len(piece) != hdr["chunk_len"]:
                    raise Fail("chunk of %d bytes, chunk_len %d" % (len(piece), hdr["chunk_len"]))
                data += piece
                chunks += 1
        if hdr["gate_id"] != gate_id or (hdr["delay_ps"], hdr["width_ps"]) != (a.delay_ps, a.width_ps):
            raise Fail("frame header %r does not match the trigger" % hdr)
        if hdr["pixel_format"] != MONO16 or (hdr["width"], hdr["height"]) != (w, h) or len(data) != w * h * 2:
            raise Fail("frame size: %r, %d bytes" % (hdr, len(data)))
        frames.append(dict(hdr, chunks=chunks, bytes=len(data)))
    if a.out:
        with open(a.out, "wb") as f:
            f.write(data)
    print(json.dumps({"summary": {
        "identify": {"version": "%d.%d" % (vmaj, vmin), "digest": "%08x" % digest, "width": w, "height": h,
                     "scenes": scenes, "vendor": vendor, "model": model, "serial": serial, "firmware": fw},
        "read_width": width, "max_packet": dev.mps, "transfers_in": dev.transfers_in,
        "exact_multiples_in": dev.exact_multiples_in,
        "frames": frames, "ok": True}}))


if __name__ == "__main__":
    try:
        main()
    except (Fail, usb.core.USBError, struct.error) as e:
        print(json.dumps({"summary": {"ok": False, "error": str(e)}}))
        sys.exit(1)
