#!/bin/sh
# tests/vm/guest.sh [STEP...]: the real-kernel tests; runs INSIDE the VM, as root, in the repo
# root (tools/vm-test boots the VM and runs it). Sets up vcan0 (classic CAN, mtu 16) and vcan1
# (CAN FD, mtu 72), runs the steps (default: all, or $UNDIQUE_VM_STEPS), prints
# "RESULT <step>: PASS|FAIL|SKIP ..." per step and, last, exactly one line "N passed, N failed"
# (CI reads it). Exits 1 if any step failed. A SKIP counts neither as pass nor fail.
ALL_STEPS="smoke-vcan smoke-python-can smoke-isotp isotp-ugcp-client can-controller-client rust-vm-tests rust-vm-usb-tests"
HERE=$(cd "$(dirname "$0")" && pwd)
PY=${PYTHON:-python3}
TMP=$(mktemp -d /tmp/guest.XXXXXX)
DBC=protocols/ugcp-can.dbc
PASSED=0; FAILED=0; FAKE_PID=

if [ "$(id -u)" != 0 ] || [ "${UNDIQUE_VM:-}" != 1 ]; then
  echo "guest.sh: runs inside the VM (tools/vm-test), as root" >&2; exit 2
fi

log() { echo "guest: $*"; }
uptime_s() { cut -d' ' -f1 /proc/uptime; }

# ---------------------------------------------------------------- setup
for m in vcan can-raw can-isotp slcan can-gw; do
  modprobe "$m" 2>/dev/null || log "module $m: not loaded"
done
# USB: a virtual UDC + host controller pair (six: one per test of tests/vm_usb.rs), the
# gadget framework, and the host's ACM driver (no udev here: nothing autoloads it)
modprobe dummy_hcd num=6 2>/dev/null || log "module dummy_hcd: not loaded"
for m in libcomposite usb_f_fs usb_f_acm cdc_acm; do
  modprobe "$m" 2>/dev/null || log "module $m: not loaded"
done
mountpoint -q /sys/kernel/config || mount -t configfs none /sys/kernel/config || log "configfs: not mounted"
ip link add vcan0 type vcan && ip link set vcan0 mtu 16 && ip link set up vcan0 || log "vcan0 setup failed"
ip link add vcan1 type vcan && ip link set vcan1 mtu 72 && ip link set up vcan1 || log "vcan1 setup failed"
ip -details link show vcan0 | head -1; ip -details link show vcan1 | head -1

# ---------------------------------------------------------------- steps (each returns 0 = pass)
step_smoke_vcan() {
  candump -n 1 vcan0 > "$TMP/cd0.txt" & p0=$!
  candump -n 1 vcan1 > "$TMP/cd1.txt" & p1=$!
  sleep 0.5
  cansend vcan0 123#DEADBEEF
  # CAN FD: ## then the flags nibble; 12 data bytes (DLC 9 pads to 12)
  cansend vcan1 456##1112233445566778899AABBCC
  ( sleep 10; kill $p0 $p1 2>/dev/null ) & w=$!
  wait $p0; wait $p1; kill $w 2>/dev/null
  cat "$TMP/cd0.txt" "$TMP/cd1.txt"
  grep -q '123 *\[4\] *DE AD BE EF' "$TMP/cd0.txt" &&
    grep -q '456 *\[12\] *11 22 33 44 55 66 77 88 99 AA BB CC' "$TMP/cd1.txt"
}

step_smoke_python_can() {
  timeout 120 "$PY" "$HERE/smoke_python_can.py" --channel vcan0 --dbc "$DBC"
}

step_smoke_isotp() {
  timeout 60 "$PY" "$HERE/smoke_isotp.py" --channel vcan0
}

# The clients' self-tests: against tests/vm/fake_device.py (started once for both steps)
start_fake() {
  [ -n "$FAKE_PID" ] && return 0
  "$PY" "$HERE/fake_device.py" --can vcan0 --isotp vcan0 --isotp-fd vcan1 --busy-ms 40 --duration 600 \
    > "$TMP/fake.txt" 2>&1 & FAKE_PID=$!
  i=0
  while ! grep -q "fake-device: ready" "$TMP/fake.txt"; do
    i=$((i + 1)); [ $i -gt 600 ] && { cat "$TMP/fake.txt"; return 1; }
    kill -0 $FAKE_PID 2>/dev/null || { cat "$TMP/fake.txt"; return 1; }
    sleep 0.1
  done
}

stop_fake() {
  [ -n "$FAKE_PID" ] || return 0
  kill $FAKE_PID 2>/dev/null; wait $FAKE_PID 2>/dev/null; FAKE_PID=
}

step_isotp_ugcp_client() {
  start_fake || return 1
  timeout 120 "$PY" "$HERE/isotp_ugcp.py" --self-test || return 1
  timeout 120 "$PY" "$HERE/isotp_ugcp.py" --channel vcan0 --tx-id 0x700 --rx-id 0x708 \
    --write-delay-ps 12345 --timeout 10 || return 1
  timeout 120 "$PY" "$HERE/isotp_ugcp.py" --channel vcan1 --fd --write-delay-ps 777 --timeout 10
}

step_can_controller_client() {
  start_fake || return 1
  # 10 triggers 150 ms apart; the fake is busy 40 ms after each, so all give frames; then two
  # triggers closer than that (one Overtrigger) and a GateWidth 0 (an Error event)
  timeout 180 "$PY" "$HERE/can_controller.py" --channel vcan0 --dbc "$DBC" --triggers 10 \
    --delay-ps 10000 --width-ps 3000 --period-ms 150 --settle-s 1 --min-heartbeats 5 \
    > "$TMP/cc.txt" || { cat "$TMP/cc.txt"; return 1; }
  grep -v '"msg": "Heartbeat"\|"msg": "Counters"' "$TMP/cc.txt" | head -6; tail -1 "$TMP/cc.txt"
  tail -1 "$TMP/cc.txt" | grep -q '"frame_ready": 10,' || return 1
  timeout 180 "$PY" "$HERE/can_controller.py" --channel vcan0 --dbc "$DBC" --triggers 3 \
    --gates 1000:3000,2000:3000,3000:0 --no-strict --period-ms 1 --settle-s 0.5 --quiet > "$TMP/cc2.txt" \
    || { cat "$TMP/cc2.txt"; return 1; }
  cat "$TMP/cc2.txt"
  grep -q '"frame_ready": 1,.*"overtriggers": 1, "error_events": 1,' "$TMP/cc2.txt"
}

step_rust_vm_tests() {
  bin=$(ls -t target/release/deps/vm_linux-* 2>/dev/null | grep -v '\.d$' | while read -r f; do
          [ -x "$f" ] && echo "$f" && break; done)
  if [ -z "$bin" ]; then SKIPPED="not built"; return 0; fi
  # the fake device of the client steps answers on the same ids (0x100.., 0x700/0x708): stop it
  stop_fake
  log "running $bin"
  UNDIQUE_VM=1 timeout 900 "$bin" --include-ignored --test-threads=1 --nocapture
}

step_rust_vm_usb_tests() {
  bin=$(ls -t target/release/deps/vm_usb-* 2>/dev/null | grep -v '\.d$' | while read -r f; do
          [ -x "$f" ] && echo "$f" && break; done)
  if [ -z "$bin" ]; then SKIPPED="not built"; return 0; fi
  [ -d /sys/kernel/config/usb_gadget ] && [ -e /sys/class/udc/dummy_udc.5 ] || { log "no configfs gadgets / dummy_udc"; return 1; }
  log "running $bin"
  UNDIQUE_VM=1 timeout 600 "$bin" --include-ignored --test-threads=1 --nocapture
}

# ---------------------------------------------------------------- run
[ $# -gt 0 ] || set -- ${UNDIQUE_VM_STEPS:-$ALL_STEPS}
for s in "$@"; do
  fn=step_$(echo "$s" | tr - _)
  if ! command -v "$fn" >/dev/null 2>&1; then
    echo "RESULT $s: FAIL (no such step)"; FAILED=$((FAILED + 1)); continue
  fi
  log "--- $s (guest uptime $(uptime_s) s)"
  t0=$(uptime_s); SKIPPED=
  "$fn"; rc=$?
  dt=$(awk -v a="$t0" -v b="$(uptime_s)" 'BEGIN { printf "%.1f", b - a }')
  log "$s: rc $rc after ${dt} s"
  if [ -n "$SKIPPED" ]; then echo "RESULT $s: SKIP ($SKIPPED)"
  elif [ $rc = 0 ]; then echo "RESULT $s: PASS"; PASSED=$((PASSED + 1))
  else echo "RESULT $s: FAIL"; FAILED=$((FAILED + 1)); fi
done
[ -n "$FAKE_PID" ] && kill $FAKE_PID 2>/dev/null
rm -rf "$TMP"
echo "$PASSED passed, $FAILED failed"
[ $FAILED = 0 ]
