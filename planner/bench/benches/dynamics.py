"""``crp bench dynamics``: seed 001's 20 s circle on seed001-tdcr at 100 Hz (2000 steps), per-step
inverse dynamics (tip path -> tensions) and forward simulation of the planned tensions, as time
per step and real-time factor, beside a baseline measured in the same run: scipy ``solve_ivp`` +
``root`` single shooting of the same time step (same equations, same history; its tip is checked
against the collocation step). The baseline's circle time is its median step times 2000 (running
2000 shooting steps would take hours).

Wall-clock figures on a shared machine carry the other processes' load: the result records the
load average and the process CPU time beside the wall time.
"""

from __future__ import annotations

import os
import time

import numpy as np

from planner.bench import bench_result, figure, ratio
from planner.inverse_dynamics import dynamics_model, inverse_dynamics, timed_targets
from planner.paths import preset, preset_duration
from robots.description import load_robot

BENCH = "dynamics"
SUMMARY = "Cosserat dynamics: per-step inverse and forward of the 20 s circle at 100 Hz vs scipy shooting steps"


def run(repeats: int | None = None, progress_factory=None) -> dict:
    robot = load_robot("seed001-tdcr")
    dt = 0.01
    duration = preset_duration("circle")
    times, targets = timed_targets(preset("circle"), duration, dt)
    dyn = dynamics_model(robot, dt)
    inverse_dynamics(dyn, times[:30], targets[:30])             # warm-up (first calls, caches)
    load_before = os.getloadavg()[0]
    inv_wall, inv_cpu, plan = [], [], None
    for _ in range(max(1, repeats or 1)):
        w0, c0 = time.perf_counter(), time.process_time()
        plan = inverse_dynamics(dyn, times, targets)
        inv_wall.append(time.perf_counter() - w0)
        inv_cpu.append(time.process_time() - c0)
    w0, c0 = time.perf_counter(), time.process_time()
    sim = dyn.simulate(plan.times, plan.tensions)
    fwd_wall, fwd_cpu = time.perf_counter() - w0, time.process_time() - c0
    load_after = os.getloadavg()[0]

    # baseline: scipy single shooting of single steps at three points along the circle
    base_times, agreement = [], 0.0
    state = dyn.rest_state(plan.tensions[0])
    p = dyn.params(plan.tensions[0])
    picks = {500, 1000, 1500}
    for k in range(1, plan.times.size):
        if k in picks:
            t0 = time.perf_counter()
            tip_shoot, _ = dyn.shooting_step(state, plan.tensions[k])
            base_times.append(time.perf_counter() - t0)
            nxt, _ = dyn.step(state, plan.tensions[k], p=p)
            agreement = max(agreement, float(np.linalg.norm(tip_shoot - dyn.tip(nxt))) / robot.length)
        state, _ = dyn.step(state, plan.tensions[k], p=p)
        if k >= max(picks):
            break

    steps = plan.times.size - 1
    f_inv = figure("inverse dynamics (per step, warm), per step", plan.stats["step_seconds"])
    f_fwd = figure("forward dynamics (replay of the plan), per step", sim.stats["step_seconds"])
    f_base = figure("baseline: scipy solve_ivp + root shooting of one step", base_times)
    f_inv_all = figure(f"inverse dynamics, whole {duration:g} s circle ({steps} steps), wall", inv_wall, unit="s")
    f_fwd_all = figure(f"forward dynamics, whole {duration:g} s circle ({steps} steps), wall", [fwd_wall], unit="s")
    base_circle = f_base["median"] / 1e3 * steps
    rtf_inv = duration / float(np.median(inv_wall))
    return bench_result(
        BENCH, [f_inv, f_fwd, f_base, f_inv_all, f_fwd_all],
        [ratio("inverse dynamics of the 20 s circle: real-time factor (wall)", rtf_inv, 10.0),
         ratio("inverse dynamics of the 20 s circle: real-time factor (process CPU time)",
               duration / float(np.median(inv_cpu))),
         ratio("forward dynamics of the 20 s circle: real-time factor (wall)", duration / fwd_wall),
         ratio("forward dynamics: real-time factor (process CPU time)", duration / fwd_cpu),
         ratio("baseline circle (median shooting step x 2000): real-time factor", duration / base_circle),
         ratio("baseline shooting step / inverse step (medians)", f_base["median"] / f_inv["median"]),
         ratio("baseline shooting step / forward step (medians)", f_base["median"] / f_fwd["median"])],
        checks={"baseline_tip_agreement_of_length": agreement, "plan_status": plan.status,
                "plan_max_tracking_error_m": plan.max_tracking_error,
                "iterations_per_step": plan.stats["iterations_per_step"],
                "factorisations": plan.stats["factorisations"],
                "load_average_1min": [load_before, load_after], "cores": os.cpu_count()})
