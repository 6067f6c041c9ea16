#!/usr/bin/env python3
"""Checks the emulator's GenICam XML with Aravis, a GenApi implementation
that is not ours (`undique genicam-xml > uq1.xml; tools/genicam_check.py uq1.xml`).

Aravis loads the XML as the description of its fake device. Then, for every
feature of protocols/features.toml:

* the node exists and has the GenApi class of the feature's type;
* its pValue leads to a register node of the right class, at the address and
  with the length of the register map (restated below from
  src/protocol/gige/regmap.rs, so that a slip on either side shows), with the
  table's access mode, big-endian, signed only for Integer;
* Integer and Float carry the table's range and unit, enumerations exactly
  the table's entries and codes, commands the value 1;
* a category under Root lists it.

The fake camera's memory holds the bootstrap registers but not the feature
blocks, so the GigE Vision transport nodes are also exercised through it:
values poked into their registers must read back through the nodes (bit
fields, 8-byte big-endian words) and values written through the nodes must
land in the registers.

Prints a JSON summary on stdout. Exit status: 0 all checks pass, 1 some
failed (listed under "failures"), 2 bad usage or unreadable files, 77 Aravis
(python3-gi with gir1.2-aravis-0.8) is not installed.
"""

import argparse
import json
import os
import sys
import tomllib

# The register map's contract (src/protocol/gige/regmap.rs).
FEATURE_BASE = 0x0001_0000
FEATURE_STRIDE = 0x100
REGISTER_LEN = {"Integer": 8, "Float": 8, "Boolean": 4, "Enumeration": 4, "Command": 4, "String": 256}
SCP0, SCPS0, SCPD0, SCDA0 = 0x0D00, 0x0D04, 0x0D08, 0x0D18
HEARTBEAT_TIMEOUT, CCP = 0x0938, 0x0A00
TICK_FREQUENCY_HIGH, TICK_FREQUENCY_LOW = 0x093C, 0x0940
TIMESTAMP_CONTROL, USER_NAME, TL_PARAMS_LOCKED = 0x0944, 0x00E8, 0xA000

# GenApi node class Aravis builds for each feature type.
NODE_CLASS = {
    "Integer": "ArvGcIntegerNode",
    "Float": "ArvGcFloatNode",
    "Boolean": "ArvGcBoolean",
    "Enumeration": "ArvGcEnumeration",
    "Command": "ArvGcCommand",
    "String": "ArvGcStringRegNode",
}
REGISTER_CLASS = {
    "Integer": "ArvGcIntRegNode",
    "Float": "ArvGcFloatRegNode",
    "Boolean": "ArvGcIntRegNode",
    "Enumeration": "ArvGcIntRegNode",
    "Command": "ArvGcIntRegNode",
}
I64_MIN, I64_MAX = -(2**63), 2**63 - 1
F64_MAX = sys.float_info.max

# Transport nodes hosts rely on: name -> (node class, register class).
TRANSPORT = {
    "PayloadSize": ("ArvGcIntegerNode", "ArvGcIntRegNode"),
    "GevSCPHostPort": ("ArvGcIntegerNode", "ArvGcMaskedIntRegNode"),
    "GevSCPSPacketSize": ("ArvGcIntegerNode", "ArvGcMaskedIntRegNode"),
    "GevSCPD": ("ArvGcIntegerNode", "ArvGcIntRegNode"),
    "GevSCDA": ("ArvGcIntegerNode", "ArvGcIntRegNode"),
    "GevHeartbeatTimeout": ("ArvGcIntegerNode", "ArvGcIntRegNode"),
    "GevCCP": ("ArvGcEnumeration", "ArvGcIntRegNode"),
    "GevTimestampTickFrequency": ("ArvGcIntegerNode", "ArvGcIntRegNode"),
    "GevTimestampControlLatch": ("ArvGcCommand", "ArvGcIntRegNode"),
    "GevTimestampValue": ("ArvGcIntegerNode", "ArvGcIntRegNode"),
    "DeviceUserID": ("ArvGcStringRegNode", None),
    "TLParamsLocked": ("ArvGcIntegerNode", "ArvGcIntRegNode"),
}


def load_aravis():
    try:
        import gi

        gi.require_version("Aravis", "0.8")
        from gi.repository import Aravis, GLib
    except (ImportError, ValueError) as e:
        print(json.dumps({"skipped": f"Aravis 0.8 is not importable: {e}"}))
        sys.exit(77)
    return Aravis, GLib


class Checker:
    def __init__(self, Aravis, GLib, gc):
        self.Aravis, self.GLib, self.gc = Aravis, GLib, gc
        self.failures = []
        self.checks = 0

    def expect(self, ok, what):
        self.checks += 1
        if not ok:
            self.failures.append(what)
        return ok

    def child(self, node, element):
        """The property node `element` of `node` (e.g. pValue), or None."""
        c = node.get_first_child()
        while c is not None:
            if c.get_node_name() == element:
                return c
            c = c.get_next_sibling()
        return None

    def register_of(self, name, node):
        p = self.child(node, "pValue")
        if not self.expect(p is not None, f"{name}: no pValue"):
            return None
        reg = p.get_linked_node()
        self.expect(reg is not None, f"{name}: pValue {p.get_string()} names no node")
        return reg

    def check_register(self, name, reg, cls, address, length, access):
        A = self.Aravis
        got_cls = reg.__gtype__.name
        self.expect(got_cls == cls, f"{name}: register {reg.get_name()} is {got_cls}, expected {cls}")
        try:
            got_address, got_length = A.GcRegister.get_address(reg), A.GcRegister.get_length(reg)
        except self.GLib.Error as e:
            self.expect(False, f"{name}: register {reg.get_name()}: {e.message}")
            return
        if address is not None:
            self.expect(got_address == address, f"{name}: address {got_address:#x}, expected {address:#x}")
        self.expect(got_length == length, f"{name}: length {got_length}, expected {length}")
        if access is not None:
            mode = reg.get_actual_access_mode().value_nick.upper()
            self.expect(mode == access, f"{name}: access {mode}, expected {access}")
        endian = self.child(reg, "Endianess")
        if cls != "ArvGcStringRegNode":
            self.expect(
                endian is not None and endian.get_string() == "BigEndian",
                f"{name}: register {reg.get_name()} is not BigEndian",
            )

    def check_feature(self, f):
        name, ty = f["name"], f["type"]
        node = self.gc.get_node(name)
        if not self.expect(node is not None, f"{name}: no node"):
            return
        got = node.__gtype__.name
        if not self.expect(got == NODE_CLASS[ty], f"{name}: node is {got}, expected {NODE_CLASS[ty]}"):
            return
        address = FEATURE_BASE + f["id"] * FEATURE_STRIDE
        length = REGISTER_LEN[ty]
        if ty == "String":
            self.check_register(name, node, "ArvGcStringRegNode", address, length, f["access"])
            return
        reg = self.register_of(name, node)
        if reg is None:
            return
        self.check_register(name, reg, REGISTER_CLASS[ty], address, length, f["access"])
        sign = self.child(reg, "Sign")
        want_sign = "Signed" if ty == "Integer" else "Unsigned"
        if ty != "Float":
            self.expect(sign is not None and sign.get_string() == want_sign, f"{name}: register sign is not {want_sign}")
        if ty == "Integer":
            lo, hi = f.get("min", I64_MIN), f.get("max", I64_MAX)
            self.expect(node.get_min() == lo, f"{name}: min {node.get_min()}, expected {lo}")
            self.expect(node.get_max() == hi, f"{name}: max {node.get_max()}, expected {hi}")
            self.expect((node.get_unit() or "") == f["unit"], f"{name}: unit {node.get_unit()!r}, expected {f['unit']!r}")
        elif ty == "Float":
            lo, hi = float(f.get("min", -F64_MAX)), float(f.get("max", F64_MAX))
            self.expect(node.get_min() == lo, f"{name}: min {node.get_min()}, expected {lo}")
            self.expect(node.get_max() == hi, f"{name}: max {node.get_max()}, expected {hi}")
            self.expect((node.get_unit() or "") == f["unit"], f"{name}: unit {node.get_unit()!r}, expected {f['unit']!r}")
        elif ty == "Enumeration":
            try:
                got_entries = {e.get_name(): e.get_value() for e in node.get_entries()}
            except self.GLib.Error as e:
                self.expect(False, f"{name}: entries: {e.message}")
                return
            want = {e["name"]: e["value"] for e in f["entries"]}
            self.expect(got_entries == want, f"{name}: entries {got_entries}, expected {want}")
        elif ty == "Command":
            value = self.child(node, "CommandValue")
            self.expect(value is not None and value.get_int64() == 1, f"{name}: CommandValue is not 1")

    def categorized(self):
        """Every feature name some category under Root lists."""
        seen, todo, features = set(), ["Root"], set()
        while todo:
            cat = todo.pop()
            if cat in seen:
                continue
            seen.add(cat)
            node = self.gc.get_node(cat)
            if node is None:
                self.expect(False, f"category {cat}: no node")
                continue
            for name in self.Aravis.GcCategory.get_features(node):
                sub = self.gc.get_node(name)
                if sub is not None and sub.__gtype__.name == "ArvGcCategory":
                    todo.append(name)
                else:
                    features.add(name)
        return features

    def check_transport(self):
        for name, (cls, reg_cls) in TRANSPORT.items():
            node = self.gc.get_node(name)
            if not self.expect(node is not None, f"{name}: no node"):
                continue
            got = node.__gtype__.name
            self.expect(got == cls, f"{name}: node is {got}, expected {cls}")
            if reg_cls is not None and got == cls:
                reg = self.register_of(name, node)
                if reg is not None:
                    self.expect(reg.__gtype__.name == reg_cls, f"{name}: register is {reg.__gtype__.name}, expected {reg_cls}")


def device_checks(c, dev, cam):
    """Transport nodes through the fake camera's bootstrap registers."""
    GLib = c.GLib

    def attempt(what, fn):
        try:
            return fn()
        except GLib.Error as e:
            c.expect(False, f"{what}: {e.message}")
            return None

    def reg(address):
        return cam.read_register(address)[1]

    # Bit field: the packet size is bits 15..0 of SCPS0; bit 30 must survive.
    cam.write_register(SCPS0, 0x4000_05DC)
    got = attempt("GevSCPSPacketSize read", lambda: dev.get_integer_feature_value("GevSCPSPacketSize"))
    c.expect(got == 1500, f"GevSCPSPacketSize reads {got} from SCPS0 = 0x400005DC, expected 1500")
    attempt("GevSCPSPacketSize write", lambda: dev.set_integer_feature_value("GevSCPSPacketSize", 9000))
    c.expect(reg(SCPS0) == 0x4000_2328, f"GevSCPSPacketSize = 9000 left SCPS0 = {reg(SCPS0):#x}, expected 0x40002328")
    cam.write_register(SCP0, 0x0000_1F90)
    got = attempt("GevSCPHostPort read", lambda: dev.get_integer_feature_value("GevSCPHostPort"))
    c.expect(got == 8080, f"GevSCPHostPort reads {got}, expected 8080")
    # Eight bytes, high word first.
    cam.write_register(TICK_FREQUENCY_HIGH, 1)
    cam.write_register(TICK_FREQUENCY_LOW, 1_000_000_000)
    got = attempt("GevTimestampTickFrequency read", lambda: dev.get_integer_feature_value("GevTimestampTickFrequency"))
    c.expect(got == (1 << 32) + 1_000_000_000, f"GevTimestampTickFrequency reads {got}, expected {(1 << 32) + 10**9}")
    for name, address, value in [
        ("GevHeartbeatTimeout", HEARTBEAT_TIMEOUT, 3000),
        ("GevSCPD", SCPD0, 1234),
        ("GevSCDA", SCDA0, 0xC0A8_0102),
    ]:
        cam.write_register(address, value)
        got = attempt(f"{name} read", lambda n=name: dev.get_integer_feature_value(n))
        c.expect(got == value, f"{name} reads {got}, expected {value}")
    cam.write_register(CCP, 2)
    got = attempt("GevCCP read", lambda: dev.get_string_feature_value("GevCCP"))
    c.expect(got == "ControlAccess", f"GevCCP reads {got!r} from CCP = 2, expected 'ControlAccess'")
    attempt("GevCCP write", lambda: dev.set_string_feature_value("GevCCP", "ExclusiveAccess"))
    c.expect(reg(CCP) == 1, f"GevCCP = ExclusiveAccess left CCP = {reg(CCP)}, expected 1")
    attempt("TLParamsLocked write", lambda: dev.set_integer_feature_value("TLParamsLocked", 1))
    c.expect(reg(TL_PARAMS_LOCKED) == 1, f"TLParamsLocked = 1 left {TL_PARAMS_LOCKED:#x} = {reg(TL_PARAMS_LOCKED)}")
    cam.write_register(TIMESTAMP_CONTROL, 0)
    attempt("GevTimestampControlLatch", lambda: dev.execute_command("GevTimestampControlLatch"))
    c.expect(reg(TIMESTAMP_CONTROL) == 2, f"GevTimestampControlLatch wrote {reg(TIMESTAMP_CONTROL)}, expected 2")
    attempt("DeviceUserID write", lambda: dev.set_string_feature_value("DeviceUserID", "uq1"))
    c.expect(reg(USER_NAME) == 0x7571_3100, f"DeviceUserID = 'uq1' left {USER_NAME:#x} = {reg(USER_NAME):#x}")


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("xml", help="the GenICam XML (undique genicam-xml)")
    ap.add_argument("--features", default=os.path.join(here, "..", "protocols", "features.toml"))
    args = ap.parse_args()
    try:
        with open(args.features, "rb") as fh:
            table = tomllib.load(fh)
        with open(args.xml, "rb") as fh:
            fh.read(1)
    except (OSError, tomllib.TOMLDecodeError) as e:
        print(json.dumps({"error": str(e)}))
        return 2

    Aravis, GLib = load_aravis()
    Aravis.set_fake_camera_genicam_filename(os.path.abspath(args.xml))
    try:
        dev = Aravis.FakeDevice.new("UQ1-CHECK")
    except GLib.Error as e:
        print(json.dumps({"error": f"Aravis cannot open a device on this XML: {e.message}"}))
        return 1
    gc = dev.get_genicam()
    if gc is None or gc.get_node("Root") is None:
        print(json.dumps({"error": "Aravis found no GenICam document (or no Root category) in the XML"}))
        return 1
    c = Checker(Aravis, GLib, gc)

    features = table["feature"]
    by_type = {}
    for f in features:
        c.check_feature(f)
        by_type[f["type"]] = by_type.get(f["type"], 0) + 1
    c.check_transport()
    listed = c.categorized()
    for name in [f["name"] for f in features] + list(TRANSPORT):
        c.expect(name in listed, f"{name}: in no category under Root")
    device_checks(c, dev, dev.get_fake_camera())

    summary = {
        "xml": args.xml,
        "aravis": Aravis._version,
        "features": len(features),
        "by_type": by_type,
        "transport_nodes": len(TRANSPORT),
        "categorized": len(listed),
        "checks": c.checks,
        "failures": c.failures,
        "ok": not c.failures,
    }
    print(json.dumps(summary, indent=2))
    sys.stdout.flush()
    # Leave without finalizing Aravis's objects: their teardown at
    # interpreter exit prints GLib criticals that are no concern of ours.
    os._exit(0 if not c.failures else 1)


if __name__ == "__main__":
    sys.exit(main())
