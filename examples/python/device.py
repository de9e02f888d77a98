#!/usr/bin/env python3
"""A UDP I/O device for the HIL stack's DAQ bridge, written from the protocol documents alone
(`interfaces/src/device.rs`, `docs/src/daq-bridge.md`). Pure Python, standard library only.

It is the other end of a plant process with `[plant.io] kind = "udp"`: it listens on
`plant.io.addr`, samples tick k when the bridge's TRIGGER k comes (the bridge's clock, and
lockstep), answers with an SI sensor frame, and applies the bridge's COMMAND for the tick
from t_k + tau_io on. The physics is the emulated cylinder of the Rust plant (eqs 1-5 of the
paper: orifice flows, chamber pressures, piston, rigid end stops) stepped by the same
fixed-step RK4 in the same order of operations, so a lockstep run through this device
reproduces the emulated device's run. Scenarios it does not model (sensor noise, valve
dynamics, the uncertainties, raw counts, a device clock) are refused by name.

    python device.py --scenario run.toml [--listen 127.0.0.1:47000]

With `hil run`, set `plant.io.emulate = false` so that the launcher does not start its own
emulator on the loopback address this device listens on.

Its watchdog follows the documented rule: no frame from the bridge for twice the bridge's
silence limit (2 x plant.io.timeout_ms; in lockstep 2 x max(timeout_ms, timing.watchdog_ms),
and at least 20 x timing.watchdog_ms + logger.stall_ms + 1 s) and it drives its valve to 0 V
and exits 3. A SAFE command puts the valve at 0 V; it exits 0 200 ms later. With
`--fault-after-tick N` it reports its own fault state (DEVICE_FAULT, valve at 0 V) after
tick N. Exit 2: a scenario it refuses.
"""
import argparse
import math
import select
import signal
import socket
import struct
import sys
import time
import tomllib

MAGIC, VERSION = b"HILD", 1
SENSOR_SI, SENSOR_COUNTS, COMMAND, TRIGGER = 1, 2, 3, 4
HEADER = struct.Struct("<4sHHQ")  # magic, version, kind, tick: 16 bytes
SENSOR = struct.Struct("<4sHHQIIQ4d4d")  # header, status, reserved, device_time_ns, SI channels, truth: 96
COMMAND_FRAME = struct.Struct("<4sHHQIidQ")  # header, flags, dac_code, volts, bridge_time_ns: 40
assert HEADER.size == 16 and SENSOR.size == 96 and COMMAND_FRAME.size == 40
END_STOP_LOW, END_STOP_HIGH, VELOCITY_VALID, TRUTH_VALID, COMMAND_MISSED, DEVICE_FAULT = 1, 2, 4, 8, 16, 32
SAFE = 1
SAFE_LINGER_NS = 200_000_000
ALIVE_SILENCE_FACTOR = 20  # the stack's lockstep rule for a starved peer (hil_node)

now_ns = time.monotonic_ns


class Refused(Exception):
    """A scenario this device does not model: the key and why."""


class Scenario:
    """The scenario values a device needs, with the built-in defaults."""

    def __init__(self, path):
        doc = tomllib.load(open(path, "rb")) if path else {}
        sec = lambda name: doc.get(name, {})  # noqa: E731
        run, timing, plant, logger = sec("run"), sec("timing"), sec("plant"), sec("logger")
        io = plant.get("io", {})
        io = {"kind": io} if isinstance(io, str) else io
        self.lockstep = run.get("mode", "realtime") == "lockstep"
        self.period_s = int(timing.get("period_us", 500)) * 1e-6
        self.io_delay_s = int(timing.get("io_delay_us", 100)) * 1e-6
        self.watchdog_ms = int(timing.get("watchdog_ms", 2000))
        self.stall_ms = int(logger.get("stall_ms", 2000))
        self.addr = io.get("addr", "127.0.0.1:0")
        self.timeout_ms = int(io.get("timeout_ms", 100))
        self.model = {"mass_kg": 30.0, "area_m2": 904.778e-6, "viscous_friction_n_s_per_m": 4000.0,
                      "leakage_m3_per_s_pa": 1e-12, "bulk_modulus_pa": 700e6,
                      "flow_gain_m3_per_s_v_sqrt_pa": 1.1969e-8, "v01_m3": 3.98e-5, "v02_m3": 3.98e-5,
                      "supply_pressure_pa": 10e6, "return_pressure_pa": 0.0}
        self.model.update({k: float(v) for k, v in sec("model").items()})
        self.plant = {"stroke_min_m": -0.04, "stroke_max_m": 0.04, "valve_limit_v": 10.0, "substeps": 8,
                      "initial_position_m": 0.0, "initial_p1_pa": 5e6, "initial_p2_pa": 5e6}
        self.plant.update({k: v for k, v in plant.items() if not isinstance(v, dict)})
        # what this device does not model is refused, by key
        if io.get("encoding", "si") != "si":
            raise Refused("plant.io.encoding: only \"si\" (this device sends SI frames)")
        if io.get("clock", "internal") != "internal":
            raise Refused("plant.io.clock: only \"internal\" (this device samples on the bridge's triggers)")
        if not sec("sensor").get("ideal", True):
            raise Refused("sensor.ideal: only true (no sensor noise or quantisation here)")
        if float(plant.get("valve", {}).get("natural_frequency_hz", 0.0)) != 0.0:
            raise Refused("plant.valve.natural_frequency_hz: only 0 (a static valve)")
        for key, value in sec("uncertainty").items():
            flat = value.get("enabled", False) if isinstance(value, dict) else value
            if flat:
                raise Refused(f"uncertainty.{key}: only the nominal cylinder (no deviations)")

    def bridge_silence_ms(self):
        """The bridge's limit on the device's silence (docs/src/daq-bridge.md)."""
        return max(self.timeout_ms, self.watchdog_ms) if self.lockstep else self.timeout_ms

    def watchdog_ns(self):
        """This device's limit on the bridge's silence: twice the bridge's own, by rule."""
        ms = 2 * self.bridge_silence_ms()
        if self.lockstep:
            ms = max(ms, ALIVE_SILENCE_FACTOR * self.watchdog_ms + self.stall_ms + 1000)
        return ms * 1_000_000


def signed_sqrt(d):
    return math.sqrt(d) if d >= 0.0 else -math.sqrt(-d)


def segment_steps(substeps, period_s, io_delay_s):
    """RK4 sub-steps of [t_k, t_k + tau) and [t_k + tau, t_k+1): in proportion, at least one each."""
    if io_delay_s <= 0.0:
        return 0, max(substeps, 1)
    n1 = max(math.ceil(substeps * io_delay_s / period_s), 1)
    n2 = max(math.ceil(substeps * (period_s - io_delay_s) / period_s), 1)
    return n1, n2


class Cylinder:
    """x = (position, velocity, P1, P2) of the valve-controlled cylinder (eqs 1-5)."""

    def __init__(self, m, p):
        self.m, self.limit = m, float(p["valve_limit_v"])
        self.lo, self.hi = float(p["stroke_min_m"]), float(p["stroke_max_m"])
        self.x = [float(p["initial_position_m"]), 0.0, float(p["initial_p1_pa"]), float(p["initial_p2_pa"])]
        self.stop = 0

    def saturate(self, u):
        return 0.0 if math.isnan(u) else min(max(u, -self.limit), self.limit)

    def deriv(self, s, u):
        m = self.m
        x, v, p1, p2 = s
        a_p, kt, ps, pr = m["area_m2"], m["flow_gain_m3_per_s_v_sqrt_pa"], m["supply_pressure_pa"], m["return_pressure_pa"]
        v1, v2 = m["v01_m3"] + a_p * x, m["v02_m3"] - a_p * x
        if u >= 0.0:
            q1, q2 = kt * u * signed_sqrt(ps - p1), kt * u * signed_sqrt(p2 - pr)
        else:
            q1, q2 = kt * u * signed_sqrt(p1 - pr), kt * u * signed_sqrt(ps - p2)
        pl = p1 - p2
        qe = -0.0 * pl + 0.0  # the leakage error of the nominal cylinder: none
        ct = m["leakage_m3_per_s_pa"]
        acc = (pl * a_p - m["viscous_friction_n_s_per_m"] * v + 0.0) / m["mass_kg"]
        dx = v
        # an end stop is a rigid, inelastic wall: it cancels any motion and force into it
        if (x <= self.lo and v <= 0.0 and acc < 0.0) or (x >= self.hi and v >= 0.0 and acc > 0.0):
            acc = 0.0
            if v == 0.0:
                dx = 0.0
        beta = m["bulk_modulus_pa"]
        return [dx, acc, beta / v1 * (-a_p * v - ct * pl + qe + q1), beta / v2 * (a_p * v + ct * pl - qe - q2)]

    def advance(self, u, duration_s, steps):
        if steps == 0 or duration_s <= 0.0:
            return
        u, h = self.saturate(u), duration_s / steps
        for _ in range(steps):
            s = self.x
            k1 = self.deriv(s, u)
            k2 = self.deriv([s[i] + 0.5 * h * k1[i] for i in range(4)], u)
            k3 = self.deriv([s[i] + 0.5 * h * k2[i] for i in range(4)], u)
            k4 = self.deriv([s[i] + h * k3[i] for i in range(4)], u)
            self.x = [s[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) for i in range(4)]
            self.stop = 0
            if self.x[0] <= self.lo:
                self.x[0], self.stop = self.lo, END_STOP_LOW
                if self.x[1] < 0.0:
                    self.x[1] = 0.0
            elif self.x[0] >= self.hi:
                self.x[0], self.stop = self.hi, END_STOP_HIGH
                if self.x[1] > 0.0:
                    self.x[1] = 0.0


class Device:
    """Per tick k, in the timing contract's order: sampling k first completes k-1 (its second
    segment with command k-1 if it came, else holding k-2: COMMAND_MISSED), then reads the
    sensors at t_k and integrates [t_k, t_k + tau) with command k-1."""

    def __init__(self, s, fault_after):
        self.s, self.plant = s, Cylinder(s.model, s.plant)
        self.n1, self.n2 = segment_steps(int(s.plant["substeps"]), s.period_s, s.io_delay_s)
        self.tick, self.u_prev, self.pending, self.safe = None, 0.0, None, False
        self.fault_after, self.last = fault_after, None
        self.samples = self.commands = self.missed = 0

    def sample(self, k):
        if self.fault_after is not None and k > self.fault_after and not self.safe:
            print(f"device.py: own fault state from tick {k}: valve at 0 V", file=sys.stderr)
            self.go_safe()
        status = 0
        if self.tick is not None:
            u = self.pending
            self.pending = None
            if u is None:
                if not self.safe:
                    self.missed += 1
                    status |= COMMAND_MISSED
                u = 0.0 if self.safe else self.u_prev
            u = 0.0 if self.safe else u
            self.plant.advance(u, self.s.period_s - self.s.io_delay_s, self.n2)
            self.u_prev = u
        x = list(self.plant.x)
        status |= self.plant.stop | VELOCITY_VALID | TRUTH_VALID | (DEVICE_FAULT if self.safe else 0)
        frame = SENSOR.pack(MAGIC, VERSION, SENSOR_SI, k, status, 0, now_ns(), x[0], x[2], x[3], x[1], *x)
        self.plant.advance(self.u_prev, self.s.io_delay_s, self.n1)
        self.tick, self.last = k, frame
        self.samples += 1
        return frame

    def command(self, tick, flags, volts):
        if flags & SAFE:
            self.go_safe()
        elif self.tick is not None and tick == self.tick and self.pending is None and not self.safe:
            self.pending = self.plant.saturate(volts)
            self.commands += 1

    def go_safe(self):
        self.safe, self.pending, self.u_prev = True, 0.0, 0.0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", help="scenario TOML (as `hil run` records it, or `hil scenario > run.toml`)")
    ap.add_argument("--listen", help="host:port to listen on (default: the scenario's plant.io.addr)")
    ap.add_argument("--fault-after-tick", type=int, help="report the device's own fault after this tick")
    args = ap.parse_args()
    try:
        s = Scenario(args.scenario)
    except Refused as e:
        print(f"error: device.py: scenario key {e}", file=sys.stderr)
        return 2
    host, port = (args.listen or s.addr).rsplit(":", 1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((host, int(port)))
    print(f"device.py: listening on {sock.getsockname()[0]}:{sock.getsockname()[1]}", file=sys.stderr, flush=True)
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, lambda *_: stop.append(1))
    d, bridge, last_heard, safe_since = Device(s, args.fault_after_tick), None, now_ns(), None
    code = 0
    while not stop:
        now = now_ns()
        if safe_since is not None and now - safe_since > SAFE_LINGER_NS:
            break
        if bridge is not None and safe_since is None and now - last_heard > s.watchdog_ns():
            d.go_safe()
            print(f"device.py: no frame from the bridge for {s.watchdog_ns() // 1_000_000} ms: valve at 0 V",
                  file=sys.stderr)
            code = 3
            break
        if not select.select([sock], [], [], 0.02)[0]:
            continue
        data, sender = sock.recvfrom(256)
        if len(data) < HEADER.size:
            continue
        magic, version, kind, tick = HEADER.unpack_from(data)
        if magic != MAGIC or version != VERSION:
            continue
        last_heard, bridge = now_ns(), sender
        if kind == TRIGGER and len(data) == HEADER.size:
            if d.tick is not None and tick == d.tick:
                sock.sendto(d.last, bridge)  # a repeated trigger: its answer was lost
            elif d.tick is None or tick > d.tick:
                # triggers lost on the way: the physics still runs through those ticks
                for j in range(0 if d.tick is None else d.tick + 1, tick):
                    d.sample(j)
                sock.sendto(d.sample(tick), bridge)
        elif kind == COMMAND and len(data) == COMMAND_FRAME.size:
            _, _, _, tick, flags, _dac, volts, _ = COMMAND_FRAME.unpack(data)
            if math.isfinite(volts):
                d.command(tick, flags, volts)
            if d.safe and safe_since is None and flags & SAFE:
                safe_since = now_ns()
    print(f"device.py: {d.samples} samples, {d.commands} commands applied, {d.missed} periods held; "
          f"valve at {d.u_prev} V", file=sys.stderr)
    return code


if __name__ == "__main__":
    sys.exit(main())
