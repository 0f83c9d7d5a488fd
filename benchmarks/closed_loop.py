"""Closed-loop cost per control step, against the floor of any Python loop.

    python benchmarks/closed_loop.py [--robot ur5] [--repeats 7] [--duration 5] [--breakdown]

For each controller: median wall time per control step over repeats of the real
loop (`darc_cli.loop.run_loop`: sensing, controller, saturation, plant RK4, trace),
and its ratio to the floor measured in the same process: an RK4 loop that calls
only `pin.aba` on the same robot (4 calls per step). Each repeat's loop run is paired
with a floor run right after it and the ratio is the median of the pairs' ratios, so a
change in the machine's load between repeats cancels. Reference precomputation is
excluded (it is cached and shared by every run). Target for `darc`: ≤ 2.5× the floor.

Plant engines (docs/design.md §9): the `darc` loop and the plant's step alone (replaying one
recorded run's torques) on the MuJoCo plant, native ``frictionloss`` and the ``tanh``
cross-check, each paired with the Pinocchio plant right before it; ratios only.

Compiled plant step: every controller runs twice, on the compiled plant step and
kinematics (``darc_cli._native``, what darc runs when it is built) and on the pure-Python
reference (:func:`darc_cli.native.python_only`, darc before its compiled step), each paired with a floor
run; and a plain MuJoCo loop (a user's forty lines: ``mj_forward``, the same task-space PD and
computed-torque laws in NumPy, ``mj_step`` with RK4 at 1 ms) on the same robot, payload and
friction. The machine may be shared: compare the ratios, measured in one process.

``--breakdown`` also times the parts of the `darc` step one at a time, replaying a
recorded run: the controller's update, the plant's RK4 step, the actuator saturation;
what the loop costs on top (sensing, stores, checks) is the total minus those parts.
"""

from __future__ import annotations

import argparse
import statistics
import time

import mujoco
import numpy as np
import pinocchio as pin

from darc_cli import native
from darc_cli.loop import run_loop
from darc_cli.simulation import Prepared, prepare

CONTROLLERS = ("pd", "nonlinear", "computed-torque", "darc")


def floor_loop(model: pin.Model, q0: np.ndarray, steps: int, dt: float) -> float:
    """Seconds for `steps` RK4 steps calling only pin.aba (zero torque), the per-step floor."""
    data = model.createData()
    q, v, tau = q0.copy(), np.zeros(model.nv), np.zeros(model.nv)
    aba = pin.aba
    start = time.perf_counter()
    for _ in range(steps):
        a1 = aba(model, data, q, v, tau).copy()
        v2 = v + 0.5 * dt * a1
        a2 = aba(model, data, q + 0.5 * dt * v, v2, tau).copy()
        v3 = v + 0.5 * dt * a2
        a3 = aba(model, data, q + 0.5 * dt * v2, v3, tau).copy()
        v4 = v + dt * a3
        a4 = aba(model, data, q + dt * v3, v4, tau).copy()
        q = q + (dt / 6.0) * (v + 2 * v2 + 2 * v3 + v4)
        v = v + (dt / 6.0) * (a1 + 2 * a2 + 2 * a3 + a4)
    return time.perf_counter() - start


def _prepare(config: dict, python: bool = False) -> Prepared:
    if python:  # the pure-Python plant and controllers, as before the compiled step
        with native.python_only():
            return prepare(config)
    return prepare(config)


def loop_time(config: dict, python: bool = False) -> tuple[float, int]:
    prep = _prepare(config, python)
    cfg = prep.config
    start = time.perf_counter()
    trace = run_loop(prep.controller, prep.plant, cfg.steps(), cfg.rate, prep.inputs,
                     max_position_error=cfg.stop.max_position_error, max_rotation_error=cfg.stop.max_rotation_error)
    elapsed = time.perf_counter() - start
    assert trace.completed, trace.stop_reason
    return elapsed, trace.steps_done


ENGINES = (("mujoco", "frictionloss"), ("mujoco", "tanh"))


def plant_step_time(config: dict) -> float:
    """Seconds per plant step alone, replaying the torques of the run ``config`` gives."""
    prep = prepare(config)
    cfg = prep.config
    trace = run_loop(prep.controller, prep.plant, cfg.steps(), cfg.rate, prep.inputs,
                     max_position_error=cfg.stop.max_position_error, max_rotation_error=cfg.stop.max_rotation_error)
    plant, tau = prep.plant, trace.tau
    plant.reset()
    return _per_step(lambda k: plant.step(k, tau[k]), trace.steps_done)


def engine_ratios(base: dict, repeats: int) -> list[tuple[str, float, float]]:
    """(engine, median loop-time ratio, median plant-step ratio) against the Pinocchio plant, paired per repeat."""
    darc = {**base, "controller": {"kind": "darc"}}
    rows = []
    for engine, coulomb in ENGINES:
        other = {**darc, "plant": {"engine": engine, "mujoco": {"coulomb": coulomb}}}
        loop_time(other)  # warm-up
        loops, steps = [], []
        for _ in range(repeats):
            t_pin, _ = loop_time(darc)
            t_mj, _ = loop_time(other)
            loops.append(t_mj / t_pin)
            steps.append(plant_step_time(other) / plant_step_time(darc))
        rows.append((f"{engine} ({coulomb})", statistics.median(loops), statistics.median(steps)))
    return rows


def _per_step(fn, steps: int) -> float:  # type: ignore[no-untyped-def]
    start = time.perf_counter()
    for k in range(steps):
        fn(k)
    return (time.perf_counter() - start) / steps


def mujoco_loop(config: dict, kind: str) -> tuple[float, int]:
    """Seconds for a plain MuJoCo loop of the run ``config`` describes: ``mj_forward``, task-space
    ``pd`` (``τ = Jᵀ(K_p e + K_d ė) + bias``) or ``computed-torque`` (``τ = M J⁻¹(ẍ_d + K_d ė + K_p e − J̇q̇)
    + bias``) in NumPy, then ``mj_step`` (RK4 at the control period, τ held) — the loop a user
    writes by hand. The model is the MuJoCo plant's (the same payload and viscous friction)."""
    from darc_cli.plants.mujoco import MujocoPlant

    prep = prepare(config)
    cfg, robot, des = prep.config, prep.robot, prep.desired
    plant = MujocoPlant(robot, cfg.model_copy(update={"plant": cfg.plant.model_copy(update={"substeps": 1})}),
                        prep.q0)
    m, d, body = plant.model, plant.data, plant.ee_body
    m.dof_frictionloss[:] = 0.0  # viscous only (as first timed): less work than darc's tanh Coulomb
    d.qpos[:], d.qvel[:] = prep.q0, 0.0
    steps, nv = cfg.steps(), m.nv
    jacp, jacr, jdp, jdr = (np.zeros((3, nv)) for _ in range(4))
    M, quat, w = np.zeros((nv, nv)), np.zeros(4), np.zeros(3)
    Lam, K = np.array(cfg.controller.Lambda), np.array(cfg.controller.K)
    Kp, Kd = (K * Lam, K) if kind == "pd" else (np.array(cfg.controller.ct_Kp), np.array(cfg.controller.ct_Kd))
    p_d, R_d, xd_dot, xd_ddot = des.p_d, des.R_d, des.xd_dot, des.xd_ddot
    start = time.perf_counter()
    for k in range(steps):
        mujoco.mj_forward(m, d)
        mujoco.mj_jacBody(m, d, jacp, jacr, body)
        J = np.vstack((jacp, jacr))
        v = d.qvel
        mujoco.mju_mat2Quat(quat, (R_d[k] @ d.xmat[body].reshape(3, 3).T).ravel())
        mujoco.mju_quat2Vel(w, quat, 1.0)
        e = np.concatenate((p_d[k] - d.xpos[body], w))
        e_dot = xd_dot[k] - J @ v
        if kind == "pd":
            tau = J.T @ (Kp * e + Kd * e_dot) + d.qfrc_bias
        else:
            mujoco.mj_jacDot(m, d, jdp, jdr, d.xpos[body], body)
            a = np.linalg.solve(J, xd_ddot[k] + Kd * e_dot + Kp * e - np.concatenate((jdp @ v, jdr @ v)))
            mujoco.mj_fullM(m, d, M)  # MuJoCo 4 signature
            tau = M @ a + d.qfrc_bias
        d.qfrc_applied[:] = tau
        mujoco.mj_step(m, d)
    elapsed = time.perf_counter() - start
    p_err = float(np.linalg.norm(p_d[steps - 1] - d.xpos[body]))
    assert np.isfinite(p_err) and p_err < 0.05, f"the MuJoCo {kind} loop lost the path ({p_err:.3f} m)"
    return elapsed, steps


def breakdown(config: dict, repeats: int) -> dict[str, float]:
    """Median µs per step of each part of the loop, each replayed alone over one recorded run."""
    prep = prepare(config)
    cfg = prep.config
    trace = run_loop(prep.controller, prep.plant, cfg.steps(), cfg.rate, prep.inputs,
                     max_position_error=cfg.stop.max_position_error, max_rotation_error=cfg.stop.max_rotation_error)
    n, dt = trace.steps_done, cfg.dt
    q, v, q_m, v_m, tau, tau_cmd = trace.q, trace.v, trace.q_meas, trace.v_meas, trace.tau, trace.tau_cmd
    plant, controller = prep.plant, prep.controller

    def plant_step(k: int) -> None:
        plant.q, plant.v = q[k], v[k]
        plant.step(k, tau[k])

    parts: dict[str, list[float]] = {"total": [], "controller": [], "plant": [], "saturation": []}
    for _ in range(repeats):
        parts["total"].append(loop_time(config)[0] / n)
        controller.reset()
        parts["controller"].append(_per_step(lambda k: controller.update(k, k * dt, q_m[k], v_m[k]), n))
        parts["plant"].append(_per_step(plant_step, n))
        parts["saturation"].append(_per_step(lambda k: plant.saturate(tau_cmd[k]), n))
    med = {name: statistics.median(times) * 1e6 for name, times in parts.items()}
    med["loop"] = med["total"] - med["controller"] - med["plant"] - med["saturation"]
    return med


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="ur5")
    parser.add_argument("--scenario", default="payload")
    parser.add_argument("--trajectory", default="circle")
    parser.add_argument("--duration", type=float, default=5.0)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--breakdown", action="store_true", help="also time darc's step part by part")
    parser.add_argument("--no-engines", action="store_true", help="skip the MuJoCo plant rows")
    args = parser.parse_args()

    base = {"robot": args.robot, "scenario": args.scenario, "trajectory": args.trajectory, "duration": args.duration}
    prep = prepare(base)
    steps, dt = prep.config.steps(), prep.config.dt
    floor_loop(prep.robot.model, prep.robot.q_home, 1000, dt)  # warm-up
    compiled = native.available()
    rows, before = [], {}
    floors = []
    for kind in CONTROLLERS:
        config = {**base, "controller": {"kind": kind}}
        loop_time(config)  # warm-up: reference cache, imports
        times, ratios, py_times, py_ratios = [], [], [], []
        for _ in range(args.repeats):  # each loop run is paired with a floor run right after it
            t, n = loop_time(config)
            floor_here = floor_loop(prep.robot.model, prep.robot.q_home, steps, dt) / steps
            times.append(t / n)
            floors.append(floor_here)
            ratios.append(t / n / floor_here)
            if compiled:  # the same loop on the pure-Python plant and controllers (before the compiled step)
                t, n = loop_time(config, python=True)
                py_times.append(t / n)
                py_ratios.append(t / n / floor_here)
        rows.append((kind, statistics.median(times), statistics.median(ratios)))
        if compiled:
            speedup = statistics.median(a / b for a, b in zip(times, py_times, strict=True))
            before[kind] = (statistics.median(py_times), statistics.median(py_ratios), speedup)
    floor = statistics.median(floors)
    print(f"closed loop on {args.robot}, {args.scenario}/{args.trajectory}, {steps} steps at {1 / dt:g} Hz, "
          f"median of {args.repeats}")
    print(native.status())
    print(f"floor (RK4, 4× pin.aba per step): {floor * 1e6:6.1f} µs/step  {1 / floor:9.0f} steps/s")
    print(f"{'controller':16s} {'µs/step':>8s} {'steps/s':>9s} {'× floor':>8s}")
    for kind, per_step, ratio in rows:
        print(f"{kind:16s} {per_step * 1e6:8.1f} {1 / per_step:9.0f} {ratio:8.2f}")
    if compiled:
        print("before (pure-Python plant and controllers) → after (compiled step), paired per repeat:")
        head = f"{'before µs':>9s} {'× floor':>8s} {'after µs':>9s} {'× floor':>8s} {'after/before':>12s}"
        print(f"{'controller':16s} {head}")
        for kind, per_step, ratio in rows:
            b_step, b_ratio, speedup = before[kind]
            print(f"  {kind:14s} {b_step * 1e6:9.1f} {b_ratio:8.2f} {per_step * 1e6:9.1f} {ratio:8.2f} {speedup:12.2f}")
        darc_step, darc_ratio = next((r[1], r[2]) for r in rows if r[0] == "darc")
        others = all(before[k][2] <= 0.5 for k in ("pd", "nonlinear", "computed-torque"))
        print(f"targets: darc ≤ 20 µs/step and ≤ 1.1× floor: "
              f"{'met' if darc_step <= 20e-6 and darc_ratio <= 1.1 else 'MISSED'} "
              f"({darc_step * 1e6:.1f} µs, {darc_ratio:.2f}×); pd, nonlinear, computed-torque ≤ 0.5× before: "
              f"{'met' if others else 'MISSED'}; stretch darc ≤ 12 µs: {'met' if darc_step <= 12e-6 else 'MISSED'}")
    mj_rows = []
    for kind in ("pd", "computed-torque"):
        config = {**base, "controller": {"kind": kind}}
        mujoco_loop(config, kind)  # warm-up
        times, vs_darc = [], []
        for _ in range(args.repeats):  # paired with darc's own loop of the same controller
            t_mj, n = mujoco_loop(config, kind)
            t_darc, _ = loop_time(config)
            times.append(t_mj / n)
            vs_darc.append(t_mj / t_darc)
        mj_rows.append((kind, statistics.median(times), statistics.median(vs_darc)))
    print("plain MuJoCo loop (mj_forward + NumPy law + mj_step, RK4 at the control period), same job:")
    print(f"{'mujoco loop':16s} {'µs/step':>8s} {'× darc':>8s}")
    for kind, per_step, ratio in mj_rows:
        print(f"mujoco-{kind:9s} {per_step * 1e6:8.1f} {ratio:8.2f}")
    if not args.no_engines:
        print("plant engines, darc controller, ratio to the Pinocchio plant (same substeps), median of pairs:")
        print(f"{'engine':24s} {'loop ×':>7s} {'plant step ×':>13s}")
        for name, loop_ratio, step_ratio in engine_ratios(base, args.repeats):
            print(f"{name:24s} {loop_ratio:7.2f} {step_ratio:13.2f}")
    if args.breakdown:
        parts = breakdown({**base, "controller": {"kind": "darc"}}, args.repeats)
        print("darc, µs per step, each part replayed alone (loop = total − parts):")
        print("  " + "  ".join(f"{name} {us:.1f}" for name, us in parts.items()))


if __name__ == "__main__":
    main()
