"""Controller micro-benchmark and the paper's Fig. 9 leader-follower experiment (V-C).

``python -m handover.bench.controller_bench`` prints both as tables.

:func:`bench_step` times one whole 1 kHz step of both arms (governor, controller, torque
filter, forward dynamics) of the Python reference and of the compiled loop
(:mod:`handover.sim.fast_arm`) side by side, with the bare pinocchio calls as the floor;
:func:`bench_controller` breaks the Python controller down into the pinocchio calls it makes.
Figures are per-thread CPU time, best of interleaved repeats, all in one process (ratios are
what to compare across machines and loads).

:func:`run_fig9` reproduces the experiment of Fig. 9: both grippers hold the box (2 kg by
default) at the pickup pose; the left arm (leader) follows a horizontal circle, the right arm's
target comes from the grasp transform stored at pickup; the simulated robot runs at 1 kHz under
:func:`handover.robot.controller.compute_control`. It reports the tracking RMSE of both arms
(paper: 1.77 cm leader, 1.82 cm follower; nothing here is tuned to match) and how well the
grasp transform holds.

Circle (defaults): radius 0.10 m in the horizontal plane through the leader's pickup position,
starting at that position (centre 0.10 m behind it, −x), counter-clockwise seen from above,
period 8 s (tangential speed 7.9 cm/s), two turns, the angular rate ramped up smoothly over the
first second (so the start has no velocity step); the leader's orientation is held at its
pickup orientation.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin

from handover.robot.controller import ControllerGains, compute_control
from handover.robot.ik import solve_pickup_q
from handover.robot.leader_follower import (
    build_grasp_transform,
    compute_dual_arm_target,
    compute_grasp_deviation,
)
from handover.robot.loop import ArmControlLoop
from handover.robot.model import attach_payload, build_dual_arm_model, build_payload_at_grasp
from handover.robot.safety import SafetyGovernor, SafetyLimits
from handover.robot.targets import DualArmTarget
from handover.sim.arm_dynamics import SimArmBackend

__all__ = ["bench_controller", "bench_step", "main", "run_fig9"]


def _cpu_us(fn: Callable[[], object], n_calls: int) -> float:
    """This thread's CPU time per call (µs) over ``n_calls`` calls."""
    t0 = time.thread_time_ns()
    for _ in range(n_calls):
        fn()
    return (time.thread_time_ns() - t0) / n_calls / 1e3


def _best_interleaved(runs: dict[str, Callable[[], float]], repeats: int) -> dict[str, float]:
    """Best of ``repeats`` of each run, interleaved (a load change hits every figure alike)."""
    for fn in runs.values():
        fn()  # warm-up: first calls, caches
    best = dict.fromkeys(runs, math.inf)
    for _ in range(repeats):
        for name, fn in runs.items():
            best[name] = min(best[name], fn())
    return best


class _Drive:
    """Both arms holding a 2 kg box at the pickup pose, tracking a 0.1 m circle (8 s period)
    with an orientation wobble: the rate limiter and the whole step are active. A target
    arrives every 10 steps (built and delivered outside the timed code)."""

    def __init__(self, step: str) -> None:
        from handover.msgs import ArmTarget, PoseTarget
        from handover.sim.arm_dynamics import SimBox
        from handover.sim.fast_arm import FastArmControlLoop

        free = build_dual_arm_model()
        q0, pickup = solve_pickup_q(free)
        centre = 0.5 * (pickup.left.translation_m + pickup.right.translation_m)
        loaded = attach_payload(free, build_payload_at_grasp(free, q0, 2.0, centre))
        self.backend = SimArmBackend(loaded, q0, box=SimBox(2.0, centre))
        cls = FastArmControlLoop if step == "compiled" else ArmControlLoop
        self.loop = cls(loaded, self.backend, ControllerGains(), SafetyLimits(), q0)
        self.k = 0
        self._pickup = pickup
        self._msg = (ArmTarget, PoseTarget)

    def send_target(self) -> None:
        arm_target, pose_target = self._msg
        t = self.k / 1000.0
        phase = 2 * math.pi * t / 8.0
        offset = np.array([0.1 * (math.cos(phase) - 1.0), 0.1 * math.sin(phase), 0.0])
        yaw = 0.2 * math.sin(2 * math.pi * t / 4.0)
        rot = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
        from handover.spatial import quaternion_multiply_wxyz

        q = quaternion_multiply_wxyz(rot, self._pickup.left.wxyz)
        left, right = self._pickup.left.translation_m, self._pickup.right.translation_m
        self.loop.on_target(
            self.k * 1_000_000,
            arm_target(
                seq=self.k + 1,
                stamp_ns=self.k * 1_000_000,
                left=pose_target(position_in_robot_m=left + offset, orientation_in_robot_wxyz=q),
                right=pose_target(position_in_robot_m=right + offset, orientation_in_robot_wxyz=q),
            ),
        )

    def steps(self, per_call: int, n_steps: int) -> float:
        """CPU µs per step, ``per_call`` steps per call (1: ``tick``; else ``run``)."""
        chunk = max(per_call, 10)
        total = 0
        n = 0
        while n < n_steps:
            self.send_target()
            t0 = time.thread_time_ns()
            if per_call == 1:
                for k in range(self.k, self.k + chunk):
                    self.loop.tick(k * 1_000_000)
            else:
                for k in range(self.k, self.k + chunk, per_call):
                    self.loop.run(k * 1_000_000, per_call, 1_000_000)
            total += time.thread_time_ns() - t0
            self.k += chunk
            n += chunk
        return total / n / 1e3


def _floor_python(backend: SimArmBackend, n_calls: int) -> float:
    """CPU µs of the bare pinocchio work of one step through pin's Python bindings."""
    model = backend.model
    pm, data, sim_data = model.pin_model, model.create_data(), model.create_data()
    r = backend.read()
    q, dq, tau = r.q_rad, r.dq_rad_s, np.zeros(14)

    def calls() -> None:
        pin.computeJointJacobians(pm, data, q)
        pin.updateFramePlacements(pm, data)
        pin.computeGeneralizedGravity(pm, data, q)
        pin.aba(pm, sim_data, q, dq, tau)

    return _cpu_us(calls, n_calls)


def bench_step(n_steps: int = 2000, repeats: int = 7) -> dict[str, float]:
    """µs of CPU per 1 kHz step of both arms (governor, controller, torque filter, dynamics),
    best of ``repeats`` interleaved runs of ``n_steps`` steps:

    - ``python_step_us``: ``ArmControlLoop.tick`` on ``SimArmBackend`` (the reference);
    - ``compiled_k1_us`` / ``compiled_k10_us`` / ``compiled_k100_us``: the compiled loop, one
      step per call (``tick``), 10 (the lockstep's batch between planner ticks) and 100 (the
      call overhead amortised away);
    - ``floor_cpp_us``: computeJointJacobians + updateFramePlacements +
      computeGeneralizedGravity + aba called from C++, the least any implementation of this
      step computes; ``floor_python_us``: the same four calls through pin's bindings.

    Without the extension only the Python figures are there (``compiled_error`` says why).
    """
    from handover.sim.fast_arm import FastArmControlLoop, compiled_step_error

    if n_steps < 10 or repeats < 1:
        raise ValueError("n_steps must be >= 10 and repeats >= 1")
    ref = _Drive("python")
    runs: dict[str, Callable[[], float]] = {
        "python_step_us": lambda: ref.steps(1, n_steps),
        "floor_python_us": lambda: _floor_python(ref.backend, n_steps),
    }
    error = compiled_step_error()
    if error is None:
        fast = _Drive("compiled")
        assert isinstance(fast.loop, FastArmControlLoop)
        core = fast.loop._core
        runs |= {
            "compiled_k1_us": lambda: fast.steps(1, n_steps),
            "compiled_k10_us": lambda: fast.steps(10, n_steps),
            "compiled_k100_us": lambda: fast.steps(100, n_steps),
            "floor_cpp_us": lambda: float(core.time_pinocchio_floor(n_steps)[1]),
        }
    out: dict[str, Any] = _best_interleaved(runs, repeats)
    if error is not None:
        out["compiled_error"] = error
    else:
        out["speedup_k10"] = out["python_step_us"] / out["compiled_k10_us"]
        out["compiled_k10_over_floor"] = out["compiled_k10_us"] / out["floor_cpp_us"]
    return out


def bench_controller(n_steps: int = 5000, repeats: int = 5) -> dict[str, float]:
    """µs of CPU per call (best of ``repeats`` interleaved runs): the Python controller for both
    arms next to the pinocchio calls it makes.

    Keys: ``controller_us`` (:func:`compute_control`, both arms), ``pinocchio_in_controller_us``
    (sum of the bare calls it makes: computeJointJacobians, updateFramePlacements,
    getFrameJacobian×2, computeGeneralizedGravity), each of those alone, ``aba_us`` (the
    simulator's forward dynamics, for scale), ``governor_command_us`` and
    ``torque_guard_us`` (the safety work per step), ``loop_step_us`` (governor + controller +
    torque guards, what the 1 kHz loop spends), and ``controller_over_pinocchio`` (ratio).
    """
    if n_steps < 1:
        raise ValueError("n_steps must be >= 1")
    model = build_dual_arm_model()
    q0, pickup = solve_pickup_q(model)
    data = model.create_data()
    pm = model.pin_model
    rng = np.random.default_rng(0)
    q = np.array(q0) + rng.normal(0.0, 0.02, q0.shape)
    dq = rng.normal(0.0, 0.1, q0.shape)
    tau = np.zeros_like(q)
    gains = ControllerGains()
    fl, fr = model.left_gripper_frame_id, model.right_gripper_frame_id
    lwa = pin.LOCAL_WORLD_ALIGNED
    governor = SafetyGovernor(model)
    governor.filter_target(0, pickup)
    clock = [0]

    def governed() -> DualArmTarget | None:
        clock[0] += 1000  # 1 µs of simulated time: stays far inside the watchdog
        return governor.command(clock[0], pickup)

    def loop_step() -> object:
        target = governed()
        assert target is not None
        out = compute_control(model, data, q, dq, target, gains)
        return governor.filter_torque(q, out.tau_nm)

    out = compute_control(model, data, q, dq, pickup, gains)
    calls: dict[str, Callable[[], object]] = {
        "controller_us": lambda: compute_control(model, data, q, dq, pickup, gains),
        "computeJointJacobians_us": lambda: pin.computeJointJacobians(pm, data, q),
        "updateFramePlacements_us": lambda: pin.updateFramePlacements(pm, data),
        "getFrameJacobian_x2_us": lambda: (
            pin.getFrameJacobian(pm, data, fl, lwa),
            pin.getFrameJacobian(pm, data, fr, lwa),
        ),
        "computeGeneralizedGravity_us": lambda: pin.computeGeneralizedGravity(pm, data, q),
        "aba_us": lambda: pin.aba(pm, data, q, dq, tau),
        "governor_command_us": governed,
        "torque_guard_us": lambda: governor.filter_torque(q, out.tau_nm),
        "loop_step_us": loop_step,
    }
    results = _best_interleaved(
        {name: functools.partial(_cpu_us, fn, n_steps) for name, fn in calls.items()}, repeats
    )
    results["pinocchio_in_controller_us"] = (
        results["computeJointJacobians_us"]
        + results["updateFramePlacements_us"]
        + results["getFrameJacobian_x2_us"]
        + results["computeGeneralizedGravity_us"]
    )
    results["controller_over_pinocchio"] = (
        results["controller_us"] / results["pinocchio_in_controller_us"]
    )
    return results


def _smoothstep(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


def run_fig9(
    payload_kg: float = 2.0,
    *,
    radius_m: float = 0.10,
    period_s: float = 8.0,
    n_turns: float = 2.0,
    ramp_s: float = 1.0,
    dt_s: float = 1e-3,
    gains: ControllerGains | None = None,
    controller_knows_payload: bool = True,
    record: bool = False,
) -> dict[str, Any]:
    """Fig. 9: the leader (left) circles, the follower keeps the grasp; see the module docstring.

    ``controller_knows_payload``: the controller's gravity model includes the box (its mass is
    given by the caller); False compensates the arms only and leaves the box to the PD term.
    ``record``: also return the trajectories (``"trajectory"``: dict of arrays, positions in m).

    Returned figures (m, deg): ``leader_rmse_m``, ``follower_rmse_m`` (3-D position error,
    desired minus actual, over the whole motion), ``*_rmse_after_ramp_m`` (after the first
    ``ramp_s + period_s/4``), ``*_max_error_m``, ``*_orientation_rms_deg``,
    ``grasp_rms_m``/``grasp_rms_deg`` and ``grasp_max_m``/``grasp_max_deg`` (deviation of the
    actual relative gripper transform from the stored one).
    """
    if not (payload_kg >= 0 and math.isfinite(payload_kg)):
        raise ValueError("payload_kg must be finite and >= 0")
    if not (radius_m > 0 and period_s > 0 and n_turns > 0 and ramp_s >= 0 and dt_s > 0):
        raise ValueError("radius_m, period_s, n_turns, dt_s must be > 0 and ramp_s >= 0")
    gains = gains if gains is not None else ControllerGains()
    free = build_dual_arm_model()
    q0, pickup = solve_pickup_q(free)
    loaded = (
        attach_payload(free, build_payload_at_grasp(free, q0, payload_kg))
        if payload_kg > 0
        else free
    )
    ctrl_model = loaded if controller_knows_payload else free
    data = ctrl_model.create_data()
    sim = SimArmBackend(loaded, q0, dt_s=dt_s)

    # Settle on the pickup pose for 0.5 s, then store the grasp from the *measured* poses.
    for _ in range(round(0.5 / dt_s)):
        r = sim.read()
        sim.command_torque(
            compute_control(ctrl_model, data, r.q_rad, r.dq_rad_s, pickup, gains).tau_nm
        )
    left0, right0 = sim.gripper_poses()
    grasp = build_grasp_transform(left0, right0)
    rot0 = np.array(left0.rotation)
    p0 = np.array(left0.translation)
    centre = p0 - np.array([radius_m, 0.0, 0.0])
    omega = 2.0 * math.pi / period_s
    # Phase for a rate ramped by smoothstep over ramp_s: φ(t) = Ω ∫ s(t) dt (integrated below).
    total_s = ramp_s + n_turns * period_s
    n = round(total_s / dt_s)

    des = np.empty((n, 2, 3))
    act = np.empty((n, 2, 3))
    ori = np.empty((n, 2))
    grasp_dev = np.empty((n, 2))
    phase = 0.0
    for k in range(n):
        t = k * dt_s
        leader = pin.SE3(
            rot0, centre + radius_m * np.array([math.cos(phase), math.sin(phase), 0.0])
        )
        target: DualArmTarget = compute_dual_arm_target(leader, grasp, "left")
        r = sim.read()
        out = compute_control(ctrl_model, data, r.q_rad, r.dq_rad_s, target, gains)
        sim.command_torque(out.tau_nm)
        des[k, 0] = target.left.translation_m
        des[k, 1] = target.right.translation_m
        act[k, 0] = out.left.pose.translation_m
        act[k, 1] = out.right.pose.translation_m
        ori[k] = (out.left.orientation_error_rad, out.right.orientation_error_rad)
        grasp_dev[k] = compute_grasp_deviation(
            out.left.pose.to_se3(), out.right.pose.to_se3(), grasp
        )
        ramp = _smoothstep((t + 0.5 * dt_s) / ramp_s) if ramp_s > 0 else 1.0
        phase += omega * ramp * dt_s

    err = np.linalg.norm(des - act, axis=2)  # (n, 2)
    after = round((ramp_s + period_s / 4) / dt_s)

    def rms(x: Any) -> float:
        return float(np.sqrt(np.mean(np.square(x)))) if len(x) else math.nan

    result: dict[str, Any] = {
        "payload_kg": payload_kg,
        "radius_m": radius_m,
        "period_s": period_s,
        "n_turns": n_turns,
        "ramp_s": ramp_s,
        "dt_s": dt_s,
        "controller_knows_payload": controller_knows_payload,
        "leader_rmse_m": rms(err[:, 0]),
        "follower_rmse_m": rms(err[:, 1]),
        "leader_rmse_after_ramp_m": rms(err[after:, 0]),
        "follower_rmse_after_ramp_m": rms(err[after:, 1]),
        "leader_max_error_m": float(err[:, 0].max()),
        "follower_max_error_m": float(err[:, 1].max()),
        "leader_orientation_rms_deg": math.degrees(rms(ori[:, 0])),
        "follower_orientation_rms_deg": math.degrees(rms(ori[:, 1])),
        "grasp_rms_m": rms(grasp_dev[:, 0]),
        "grasp_rms_deg": math.degrees(rms(grasp_dev[:, 1])),
        "grasp_max_m": float(grasp_dev[:, 0].max()),
        "grasp_max_deg": math.degrees(float(grasp_dev[:, 1].max())),
        "torque_saturations": sim.saturations,
        "joint_limit_hits": sim.limit_hits,
        "steps": n,
    }
    if record:
        result["trajectory"] = {
            "t_s": np.arange(n) * dt_s,
            "desired_m": des,
            "actual_m": act,
            "grasp_deviation": grasp_dev,
        }
    return result


def main() -> dict[str, object]:
    """Print the step benchmark, the controller's breakdown and the Fig. 9 figures as tables;
    return them (``bench controller --json`` prints that)."""
    step = bench_step()
    print("One 1 kHz step, both arms (governor, controller, torque filter, dynamics): µs of CPU")
    print("per step, best of 7 interleaved runs of 2000 steps")
    print(f"{'':<44}{'µs':>10}")
    labels = {
        "python_step_us": "Python reference (ArmControlLoop.tick)",
        "compiled_k1_us": "compiled, 1 step per call (tick)",
        "compiled_k10_us": "compiled, 10 steps per call (lockstep batch)",
        "compiled_k100_us": "compiled, 100 steps per call",
        "floor_cpp_us": "floor: the bare pinocchio calls, from C++",
        "floor_python_us": "floor: the same calls through pin's Python",
    }
    for key, label in labels.items():
        if key in step:
            print(f"{label:<44}{step[key]:>10.2f}")
    if "compiled_error" in step:
        print(f"(no compiled step: {step['compiled_error']})")
    else:
        print(
            f"speed-up at 10 per call: {step['speedup_k10']:.1f}x; compiled step / C++ floor: "
            f"{step['compiled_k10_over_floor']:.2f}"
        )
    print()
    bench = bench_controller()
    print("Python controller, both arms (µs of CPU per call, best of 5 × 5000)")
    print(f"{'call':<34}{'µs':>10}")
    for key, value in bench.items():
        label = key.removesuffix("_us")
        print(f"{label:<34}{value:>10.2f}")
    print()
    print("Fig. 9: leader (left) circle, follower from the grasp transform, 1 kHz simulation")
    rows = [run_fig9(), run_fig9(controller_knows_payload=False)]
    header = (
        f"{'case':<24}{'leader RMSE cm':>16}{'follower RMSE cm':>18}"
        f"{'grasp RMS mm':>14}{'grasp RMS deg':>15}"
    )
    print(header)
    print(f"{'paper':<24}{1.77:>16.2f}{1.82:>18.2f}{'-':>14}{'-':>15}")
    for row in rows:
        case = "box in g(q)" if row["controller_knows_payload"] else "box not in g(q)"
        print(
            f"{case:<24}{100 * row['leader_rmse_m']:>16.2f}{100 * row['follower_rmse_m']:>18.2f}"
            f"{1000 * row['grasp_rms_m']:>14.2f}{row['grasp_rms_deg']:>15.3f}"
        )
    r = rows[0]
    print(
        f"(radius {r['radius_m']} m, period {r['period_s']} s, {r['n_turns']} turns, "
        f"{r['payload_kg']} kg box, ramp {r['ramp_s']} s; after the ramp: leader "
        f"{100 * r['leader_rmse_after_ramp_m']:.2f} cm, follower "
        f"{100 * r['follower_rmse_after_ramp_m']:.2f} cm)"
    )
    return {"step": step, "controller": bench, "fig9": rows}


if __name__ == "__main__":
    main()
