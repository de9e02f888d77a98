#!/usr/bin/env python3
"""A plant process for the HIL stack, written from `interfaces/README.md` alone.

It replaces the Rust `hil-plant` as the clock owner of a run: it joins the domain, waits
for the Ready barrier, announces RUNNING, runs the ticks (sensor k -> wait for command k
-> apply it at t_k + tau_io) and ends with the valve at 0 V and FINISHED. The physics is
the valve-controlled symmetric cylinder (eqs 1-5 of the paper: orifice flows, chamber
pressures, piston) stepped by fixed-step RK4; no valve dynamics, friction model, sensor
noise or safety envelope. It reads the run's timing and model from the scenario TOML the
Rust services get (`hil scenario > run.toml`), falling back to the built-in defaults.

    python plant.py --domain D --scenario run.toml [--mode lockstep] [--no-logger]

Exit code as the Rust services: 0 completed or interrupted, 3 the run ended by a fault or
a dead peer, 1 it could not start. Needs the iceoryx2 Python package of the Rust side's
version (`pip install iceoryx2==0.10.0`).
"""
import argparse
import ctypes
import math
import os
import signal
import sys
import time
import tomllib

import iceoryx2 as iox2

u32, i32, u64, f64 = ctypes.c_uint32, ctypes.c_int32, ctypes.c_uint64, ctypes.c_double


def payload(name, fields):
    """A #[repr(C)] payload: iceoryx2 matches the type name, size and alignment."""
    return type(name, (ctypes.Structure,), {"_fields_": fields, "type_name": staticmethod(lambda: "hil::" + name)})


SensorSample = payload("SensorSample", [("tick", u64), ("sample_time_ns", u64), ("position_m", f64),
                                        ("p1_pa", f64), ("p2_pa", f64), ("velocity_m_per_s", f64),
                                        ("status", u32), ("reserved", u32), ("published_mono_ns", u64)])
Command = payload("Command", [("tick", u64), ("valve_voltage_v", f64), ("status", u32), ("reserved", u32),
                              ("compute_ns", u64), ("sensor_received_mono_ns", u64), ("published_mono_ns", u64)])
PlantState = payload("PlantState", [("tick", u64), ("sample_time_ns", u64), ("position_m", f64),
                                    ("velocity_m_per_s", f64), ("p1_pa", f64), ("p2_pa", f64),
                                    ("applied_voltage_v", f64), ("status", u32), ("fault_detail", u32)])
Telemetry = payload("Telemetry", [("tick", u64), ("service", u32), ("status", u32), ("deadline_mono_ns", u64),
                                  ("wake_mono_ns", u64), ("peer_mono_ns", u64), ("done_mono_ns", u64),
                                  ("compute_ns", u64), ("misses_total", u64)])
RunStatus = payload("RunStatus", [("phase", u32), ("reason", u32), ("t0_mono_ns", u64), ("period_ns", u64),
                                  ("ticks", u64), ("deadline_misses", u64), ("valve_voltage_v", f64)])
Ready = payload("Ready", [("service", u32), ("pid", u32), ("published_mono_ns", u64)])
ServiceInfo = payload("ServiceInfo", [("service", u32), ("pid", u32), ("priority", u32), ("cpu", i32),
                                      ("lock_memory", u32), ("allocations_counted", u32), ("loop_ticks", u64),
                                      ("loop_allocations", u64), ("resident_bytes_start", u64),
                                      ("resident_bytes_end", u64), ("delivery_wait_ns", u64),
                                      ("delivery_long_waits", u64)])
for t, size in [(SensorSample, 64), (Command, 48), (PlantState, 64), (Telemetry, 64), (RunStatus, 48),
                (Ready, 16), (ServiceInfo, 72)]:
    assert ctypes.sizeof(t) == size and ctypes.alignment(t) == 8, t

CONTRACT_VERSION, CONTRACT_ATTRIBUTE = 5, "hil.contract_version"  # interfaces/README.md, "Contract version"
PLANT, CONTROLLER, TRAJECTORY, LOGGER = 1, 2, 3, 4
TICK, RUN_STATUS, COMMAND, PREROLL, READY = 1, 2, 4, 5, 7  # WakeReason event ids
RUNNING, FINISHED = 1, 2
COMPLETED, INTERRUPTED, DEAD_PEER, NON_FINITE, INVALID_INPUT = 1, 2, 3, 4, 6
VELOCITY_VALID, END_LOW, END_HIGH = 1, 2, 4  # SensorSample.status
DEADLINE_MISS, FAULT, PLANT_LATE = 4, 8, 16  # PlantState.status (bits 0/1: end stops)
CMD_FAULT_NON_FINITE = 2
DETAIL_CMD_NON_FINITE, DETAIL_CMD_RANGE, DETAIL_CMD_FUTURE, DETAIL_DEAD_PEER = 16, 17, 18, 48

now_ns = time.monotonic_ns  # CLOCK_MONOTONIC on Linux, like the Rust services


class Scenario:
    """The few scenario values the plant needs; defaults are those of the built-in scenario."""

    def __init__(self, path, mode, duration):
        doc = tomllib.load(open(path, "rb")) if path else {}
        g = lambda sec, key, default: doc.get(sec, {}).get(key, default)  # noqa: E731
        self.lockstep = (mode or g("run", "mode", "realtime")) == "lockstep"
        self.duration_s = float(duration if duration is not None else g("run", "duration_s", 10.0))
        self.period_ns = int(g("timing", "period_us", 500)) * 1000
        self.io_delay_ns = int(g("timing", "io_delay_us", 100)) * 1000
        # "auto" (the default): the ticks that span 10 ms, never fewer than 20 (interfaces/README.md)
        misses = g("timing", "max_consecutive_misses", "auto")
        self.max_consecutive = max(20, -(-10_000_000 // self.period_ns)) if misses == "auto" else int(misses)
        self.watchdog_ns = int(g("timing", "watchdog_ms", 2000)) * 1_000_000
        self.startup_timeout_ns = int(g("timing", "startup_timeout_ms", 10000)) * 1_000_000
        self.start_delay_ns = int(g("timing", "start_delay_ms", 50)) * 1_000_000
        # the contract: ticks planned = round(duration / T)
        self.ticks = round(self.duration_s * 1e9 / self.period_ns)
        m = {"mass_kg": 30.0, "area_m2": 904.778e-6, "viscous_friction_n_s_per_m": 4000.0,
             "leakage_m3_per_s_pa": 1e-12, "bulk_modulus_pa": 700e6, "flow_gain_m3_per_s_v_sqrt_pa": 1.1969e-8,
             "v01_m3": 3.98e-5, "v02_m3": 3.98e-5, "supply_pressure_pa": 10e6, "return_pressure_pa": 0.0}
        m.update(doc.get("model", {}))
        self.model = m
        p = {"stroke_min_m": -0.04, "stroke_max_m": 0.04, "valve_limit_v": 10.0, "substeps": 8,
             "initial_position_m": 0.0, "initial_p1_pa": 5e6, "initial_p2_pa": 5e6}
        p.update({k: v for k, v in doc.get("plant", {}).items() if not isinstance(v, dict)})
        self.plant = p


class Cylinder:
    """x = (position, velocity, P1, P2); the valve voltage u acts on the orifice flows."""

    def __init__(self, m, p):
        self.m, self.p = m, p
        self.x = [p["initial_position_m"], 0.0, p["initial_p1_pa"], p["initial_p2_pa"]]
        self.stop = 0  # END_LOW / END_HIGH

    def deriv(self, s, u):
        m = self.m
        x, v, p1, p2 = s
        a, kt, ps, pr = m["area_m2"], m["flow_gain_m3_per_s_v_sqrt_pa"], m["supply_pressure_pa"], m["return_pressure_pa"]
        ssqrt = lambda d: math.copysign(math.sqrt(abs(d)), d)  # noqa: E731  (orifice law, either direction)
        if u >= 0:
            q1, q2 = kt * u * ssqrt(ps - p1), kt * u * ssqrt(p2 - pr)
        else:
            q1, q2 = kt * u * ssqrt(p1 - pr), kt * u * ssqrt(ps - p2)
        v1, v2 = m["v01_m3"] + a * x, m["v02_m3"] - a * x
        leak = m["leakage_m3_per_s_pa"] * (p1 - p2)
        beta = m["bulk_modulus_pa"]
        return [v, (a * (p1 - p2) - m["viscous_friction_n_s_per_m"] * v) / m["mass_kg"],
                beta / v1 * (q1 - a * v - leak), beta / v2 * (-q2 + a * v + leak)]

    def advance(self, u, duration_s, steps):
        h = duration_s / steps
        for _ in range(steps):
            s = self.x
            k1 = self.deriv(s, u)
            k2 = self.deriv([s[i] + 0.5 * h * k1[i] for i in range(4)], u)
            k3 = self.deriv([s[i] + 0.5 * h * k2[i] for i in range(4)], u)
            k4 = self.deriv([s[i] + h * k3[i] for i in range(4)], u)
            self.x = [s[i] + h / 6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]) for i in range(4)]
            lo, hi = self.p["stroke_min_m"], self.p["stroke_max_m"]
            self.stop = 0
            if self.x[0] <= lo and self.x[1] <= 0:
                self.x[0], self.x[1], self.stop = lo, 0.0, END_LOW
            elif self.x[0] >= hi and self.x[1] >= 0:
                self.x[0], self.x[1], self.stop = hi, 0.0, END_HIGH


def resident_bytes():
    try:
        return int(open("/proc/self/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:
        return 0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--domain", required=True)
    ap.add_argument("--scenario", help="scenario TOML (as given to the Rust services)")
    ap.add_argument("--mode", choices=["realtime", "lockstep"])
    ap.add_argument("--duration", type=float)
    ap.add_argument("--no-logger", action="store_true", help="do not wait for a logger before tick 0")
    ap.add_argument("--no-velocity", action="store_true",
                    help="publish no velocity (no VELOCITY_VALID): the controller estimates its own")
    ap.add_argument("--spin-us", type=int, default=150,
                    help="real time: busy-wait this long before each t_k (a Python sleep wakes too late)")
    args = ap.parse_args()
    s = Scenario(args.scenario, args.mode, args.duration)
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(1))

    # Joining the domain: the host's global config (as the Rust side uses) with its prefix,
    # and, where its root directory is another user's and closed to this one, the same
    # per-user root as the Rust side (hil_interfaces::host_config)
    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    cfg = iox2.config.global_config()
    root = cfg.global_cfg.root_path.to_string()
    if os.path.exists(root.rstrip("/")) and not os.access(root.rstrip("/"), os.R_OK | os.W_OK | os.X_OK):
        cfg.global_cfg.root_path = iox2.Path.new(root.rstrip("/") + "-uid" + str(os.geteuid()) + "/")
    cfg.global_cfg.prefix = iox2.FileName.new("hil_" + args.domain + "_")
    node = (iox2.NodeBuilder.new().name(iox2.NodeName.new("plant")).config(cfg)
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled).create(iox2.ServiceType.Ipc))

    # Every service of the contract carries its version as an attribute, and is opened
    # requiring it: a peer of another version is refused at once (IncompatibleAttributes)
    # instead of failing later on a setting that changed between versions.
    contract = iox2.AttributeVerifier.new().require(iox2.AttributeKey.new(CONTRACT_ATTRIBUTE),
                                                     iox2.AttributeValue.new(str(CONTRACT_VERSION)))

    def opened(name, build):
        """A service of the run; refused (another contract version, other settings): one line, exit 1."""
        try:
            return build()
        except Exception as e:  # the binding's error types differ per call
            raise SystemExit(f"error: plant: domain '{args.domain}': cannot open service '{name}': "
                             f"{type(e).__name__} {e} (this plant speaks contract version {CONTRACT_VERSION}, "
                             f"service attribute {CONTRACT_ATTRIBUTE})")

    def topic(name, t, max_pub, max_sub, buffer, history, safe_overflow):
        return opened(name, lambda: node.service_builder(iox2.ServiceName.new(name)).publish_subscribe(t)
                      .max_publishers(max_pub).max_subscribers(max_sub).subscriber_max_buffer_size(buffer)
                      .subscriber_max_borrowed_samples(2).history_size(history)
                      .enable_safe_overflow(safe_overflow).open_or_create_with_attributes(contract))

    # data rule: lossless in lockstep, overwrite (and never block) in real time
    lossy = not s.lockstep
    strategy = iox2.BackpressureStrategy.DiscardData if lossy else iox2.BackpressureStrategy.RetryUntilDelivered
    services = {
        "sensor": topic("hil/sensor", SensorSample, 1, 4, 8192, 0, lossy),
        "command": topic("hil/command", Command, 1, 4, 8192, 0, lossy),
        "state": topic("hil/plant_state", PlantState, 1, 4, 8192, 0, lossy),
        "telemetry": topic("hil/telemetry", Telemetry, 4, 4, 8192, 0, lossy),
        "status": topic("hil/run_status", RunStatus, 1, 8, 4, 4, True),
        "ready": topic("hil/ready", Ready, 4, 8, 4, 1, True),
        "info": topic("hil/service_info", ServiceInfo, 4, 4, 16, 0, True),
    }
    events = {}
    for who in ("plant", "controller", "trajectory", "logger"):
        name = "hil/wake/" + who
        events[who] = opened(name, lambda: node.service_builder(iox2.ServiceName.new(name)).event()
                             .max_listeners(8).max_notifiers(8).event_id_max_value(15)
                             .open_or_create_with_attributes(contract))

    def publisher(name):
        return services[name].publisher_builder().max_loaned_samples(2).backpressure_strategy(strategy).create()

    commands = services["command"].subscriber_builder().buffer_size(8).create()
    ready_in = services["ready"].subscriber_builder().buffer_size(4).history_request(1).create()
    waker = events["plant"].listener_builder().create()
    sensor, state, telemetry = publisher("sensor"), publisher("state"), publisher("telemetry")
    status, ready_out, info = publisher("status"), publisher("ready"), publisher("info")
    notify = {who: events[who].notifier_builder().create() for who in ("controller", "trajectory", "logger")}
    # every port exists: announce Ready (the plant's own is for the record; nobody waits on it)
    ready_out.send_copy(Ready(PLANT, os.getpid(), now_ns()))
    events["plant"].notifier_builder().create().notify_with_custom_event_id(iox2.EventId.new(READY))

    def wait(timeout_ns):
        """Blocks on the plant's listener; returns the event ids (a notification only says 'look')."""
        return {a.id.as_value for a in waker.timed_wait(iox2.Duration.from_nanos(max(timeout_ns, 0)))}

    # Start-up barrier: Ready of every peer, kept as history on hil/ready.
    peers = {CONTROLLER: "controller", TRAJECTORY: "trajectory"}
    if not args.no_logger:
        peers[LOGGER] = "logger"
    seen, until = set(), now_ns() + s.startup_timeout_ns
    while not set(peers) <= seen:
        while (smp := ready_in.receive()) is not None:
            seen.add(smp.payload().contents.service)
        if stop:
            return 0
        if now_ns() > until:
            missing = ", ".join(n for i, n in peers.items() if i not in seen)
            print(f"error: plant: domain '{args.domain}': no Ready from {missing} within the start-up time-out",
                  file=sys.stderr)
            return 1
        wait(20_000_000)
    # A publisher that updated its connections while another process registered a
    # subscriber can miss it until the subscriber list changes again (iceoryx2 #129):
    # change it once on every data topic, so every publisher re-scans on its next send.
    for name in ("sensor", "command", "state", "telemetry"):
        services[name].subscriber_builder().buffer_size(1).create().delete()
    # connect now rather than on the first send (the Python binding has this on publishers only)
    # (and hand the peers this plant's Ready from the history: its pid lets them tell a
    # starved plant from a dead one)
    for p in (sensor, state, telemetry, status, info, ready_out):
        p.update_connections()

    everyone = list(notify.values())
    period_s, tau_s = s.period_ns * 1e-9, s.io_delay_ns * 1e-9
    sub = int(s.plant["substeps"])
    n1 = max(1, math.ceil(sub * s.io_delay_ns / s.period_ns)) if s.io_delay_ns else 0
    n2 = max(1, math.ceil(sub * (s.period_ns - s.io_delay_ns) / s.period_ns))
    t0 = now_ns() + (0 if s.lockstep else s.start_delay_ns)

    def announce(phase, reason, ticks, misses, volts):
        status.send_copy(RunStatus(phase, reason, t0, s.period_ns, ticks, misses, volts))
        for n in everyone:
            n.notify_with_custom_event_id(iox2.EventId.new(RUN_STATUS))

    def pace(deadline):
        """Sleep to `spin_us` before the deadline, then spin: returns the wake-up time."""
        early = deadline - args.spin_us * 1000 - now_ns()
        if early > 0:
            time.sleep(early * 1e-9)
        while (t := now_ns()) < deadline:
            pass
        return t

    announce(RUNNING, 0, s.ticks, 0, 0.0)
    if not s.lockstep:
        # pre-roll: empty slots on the real schedule, each answered by the controller
        slots = max(s.start_delay_ns // s.period_ns - 1, 0)
        for i in range(slots):
            deadline = t0 - (slots - i) * s.period_ns
            pace(deadline)
            for n in everyone:
                n.notify_with_custom_event_id(iox2.EventId.new(PREROLL))
            wait(deadline + s.io_delay_ns - now_ns())
            while commands.receive() is not None:
                pass

    plant = Cylinder(s.model, s.plant)
    limit = float(s.plant["valve_limit_v"])
    u_prev, misses, consecutive, done, reason = 0.0, 0, 0, 0, COMPLETED
    rss_start = 0
    for k in range(s.ticks):
        if stop:
            reason = INTERRUPTED
            break
        deadline = 0 if s.lockstep else t0 + k * s.period_ns
        wake = now_ns() if s.lockstep else pace(deadline)
        x = list(plant.x)
        stop_bits = plant.stop
        v_meas = 0.0 if args.no_velocity else x[1]
        flags = stop_bits | (0 if args.no_velocity else VELOCITY_VALID)
        published = now_ns()
        sensor.send_copy(SensorSample(k, k * s.period_ns, x[0], x[2], x[3], v_meas, flags, 0, published))
        notify["controller"].notify_with_custom_event_id(iox2.EventId.new(TICK))
        c0 = now_ns()
        if n1:
            plant.advance(u_prev, tau_s, n1)  # [t_k, t_k + tau_io): command k-1 still acts
        compute = now_ns() - c0

        # command k: until t_k + tau_io (real time) or within the watchdog (lockstep)
        due = now_ns() + s.watchdog_ns if s.lockstep else deadline + s.io_delay_ns
        cmd, received, detail = None, 0, 0
        while cmd is None and not detail:
            while (smp := commands.receive()) is not None:
                c = smp.payload().contents
                if c.tick == k:
                    cmd, received = (c.valve_voltage_v, c.status), now_ns()
                    break
                if c.tick > k:
                    detail = DETAIL_CMD_FUTURE
                    break
            if cmd is not None or detail:
                break
            if stop or now_ns() >= due:
                break
            wait(min(due - now_ns(), 100_000_000))
        if cmd is None and not detail and stop:
            reason = INTERRUPTED  # tick k is not completed and not counted
            break
        for who in ("trajectory", "logger"):
            notify[who].notify_with_custom_event_id(iox2.EventId.new(TICK))

        pstatus, end = (1 if stop_bits == END_LOW else 0) | (2 if stop_bits == END_HIGH else 0), None
        if detail:
            pstatus, end, u = pstatus | FAULT, INVALID_INPUT, 0.0
        elif cmd is None:
            misses += 1
            late = not s.lockstep and published >= deadline + s.io_delay_ns
            pstatus |= DEADLINE_MISS | (PLANT_LATE if late else 0)
            consecutive += 0 if late else 1
            u = u_prev
            if s.lockstep or consecutive >= s.max_consecutive:
                pstatus, end, detail, u = pstatus | FAULT, DEAD_PEER, DETAIL_DEAD_PEER, 0.0
        else:
            volts, cstatus = cmd
            if cstatus & CMD_FAULT_NON_FINITE or not math.isfinite(volts):
                pstatus, end, detail, u = pstatus | FAULT, NON_FINITE, DETAIL_CMD_NON_FINITE, 0.0
            elif abs(volts) > limit * (1 + 1e-9):
                pstatus, end, detail, u = pstatus | FAULT, INVALID_INPUT, DETAIL_CMD_RANGE, 0.0
            else:
                consecutive, u = 0, volts
        c1 = now_ns()
        if end is None:
            plant.advance(u, period_s - tau_s, n2)  # [t_k + tau_io, t_k+1) with command k
        compute += now_ns() - c1
        # state and timing of tick k go out after the followers were woken (off the critical path)
        state.send_copy(PlantState(k, k * s.period_ns, x[0], x[1], x[2], x[3], u, pstatus, detail))
        telemetry.send_copy(Telemetry(k, PLANT, pstatus, deadline, wake, received, now_ns(), compute, misses))
        u_prev, done = u, k + 1
        if k == 0:
            rss_start = resident_bytes()
        if end is not None:
            print(f"error: plant: fault at tick {k} (detail {detail}); valve forced to 0 V", file=sys.stderr)
            reason = end
            break

    # last act: the valve to 0 V, announced with the end of the run
    info.send_copy(ServiceInfo(PLANT, os.getpid(), 0, -1, 0, 0, max(done - 1, 0), 0, rss_start, resident_bytes(),
                                0, 0))
    announce(FINISHED, reason, done, misses, 0.0)
    print(f"plant: reason {reason} after {done} ticks, {misses} deadline misses; valve at 0 V", file=sys.stderr)
    # keep the shared memory alive until the logger has drained everything and left, at most 5 s
    until = now_ns() + 5_000_000_000
    while now_ns() < until and services["state"].dynamic_config.number_of_subscribers > 0:
        time.sleep(0.005)
    return 0 if reason in (COMPLETED, INTERRUPTED) else 3


if __name__ == "__main__":
    sys.exit(main())
