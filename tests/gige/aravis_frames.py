#!/usr/bin/python3
"""A GenICam host written against Aravis's GObject bindings only: opens the
camera at --address, sets a gate through the UGCP vendor features, takes
--frames software-triggered frames and writes each payload to OUT/N.bin,
with a JSON summary (frame ids, timestamps, sizes) on stdout.

Knows nothing of Undique's code: feature names come from the device's XML."""
import argparse, json, os, sys

import gi
gi.require_version("Aravis", "0.8")
from gi.repository import Aravis  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--address", default="127.0.0.1")
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--delay-ps", type=int, required=True)
    ap.add_argument("--width-ps", type=int, required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--no-packet-socket", action="store_true")
    ap.add_argument("--roi", help="X,Y,W,H: a region of interest, set with arv_camera_set_region")
    a = ap.parse_args()
    Aravis.update_device_list()
    cam = Aravis.Camera.new(a.address)
    dev = cam.get_device()
    summary = {"vendor": cam.get_vendor_name(), "model": cam.get_model_name(), "serial": dev.get_string_feature_value("DeviceSerialNumber")}
    dev.set_string_feature_value("PixelFormat", "Mono16")
    dev.set_string_feature_value("TriggerMode", "On")
    dev.set_string_feature_value("TriggerSource", "Software")
    dev.set_integer_feature_value("UndGateDelay", a.delay_ps)
    dev.set_integer_feature_value("UndGateWidth", a.width_ps)
    summary["gate"] = [dev.get_integer_feature_value("UndGateDelay"), dev.get_integer_feature_value("UndGateWidth"),
                       dev.get_integer_feature_value("UndGateRise"), dev.get_integer_feature_value("UndGateFall")]
    if a.roi:
        x, y, w, h = (int(v) for v in a.roi.split(","))
        cam.set_region(x, y, w, h)
    summary["region"] = list(cam.get_region())
    summary["width"], summary["height"] = dev.get_integer_feature_value("Width"), dev.get_integer_feature_value("Height")
    payload = cam.get_payload()
    stream = cam.create_stream(None, None)
    if a.no_packet_socket:
        stream.set_property("socket-buffer", Aravis.GvStreamSocketBuffer.AUTO)
    for _ in range(4):
        stream.push_buffer(Aravis.Buffer.new_allocate(payload))
    cam.start_acquisition()
    frames = []
    os.makedirs(a.out, exist_ok=True)
    for i in range(a.frames):
        cam.software_trigger()
        buf = stream.timeout_pop_buffer(5_000_000)
        if buf is None:
            raise SystemExit(json.dumps({"ok": False, "error": "no buffer for trigger %d" % i}))
        status = buf.get_status()
        if status != Aravis.BufferStatus.SUCCESS:
            raise SystemExit(json.dumps({"ok": False, "error": "buffer status %s" % status.value_nick}))
        data = buf.get_data()
        with open(os.path.join(a.out, "%d.bin" % i), "wb") as f:
            f.write(data)
        frames.append({"frame_id": buf.get_frame_id(), "timestamp": buf.get_timestamp(), "bytes": len(data),
                       "pixel_format": buf.get_image_pixel_format()})
        stream.push_buffer(buf)
    cam.stop_acquisition()
    stats = stream.get_statistics()  # (completed, failures[, underruns]) by version
    summary.update({"ok": True, "frames": frames, "payload": payload, "completed": stats[0], "failures": stats[1]})
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
