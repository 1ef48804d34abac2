"""The firmware's controllers, its power distribution, the harder plant, the baseline rows."""

from dataclasses import replace

import numpy as np
import pytest

from tinympc.experiments import baselines as bl
from tinympc.experiments import firmware as fw
from tinympc.experiments import quadrotor as qx
from tinympc.models import crazyflie as cf
from tinympc.models.plant import HARDER, NOMINAL, Plant, PlantConditions


# ------------------------------------------------------------- power distribution
def test_mix_by_hand_and_its_wrench_is_the_models():
    m = fw.mix(30000, 2000, 1000, 500)
    # m1 = T - r/2 - p/2 + y, m2 = T - r/2 + p/2 - y, m3 = T + r/2 + p/2 + y, m4 = T + r/2 - p/2 - y
    assert m.tolist() == [29000.0, 29000.0, 32000.0, 30000.0]
    p = cf.DEFAULT_PARAMETERS
    a, kt, km = p.arm_length / np.sqrt(2), p.thrust_coefficient, p.torque_coefficient
    wrench = cf.mixer() @ (m / fw.PWM_MAX)
    expected = np.array([4 * kt * 30000, 2 * a * kt * 2000, 2 * a * kt * 1000,
                         4 * km * 500]) / fw.PWM_MAX
    assert wrench == pytest.approx(expected, rel=1e-12)


def test_cap_lowers_every_motor_by_the_excess_then_clips_at_idle():
    assert fw.cap([70000, 60000, 10000, -500]).tolist() == [65535, 55535, 5535, 0]
    assert fw.cap([65535, 100, 0, 3]).tolist() == [65535, 100, 0, 3]      # within: unchanged
    assert fw.cap([-10, 20, 30, 40], idle=25).tolist() == [25, 25, 30, 40]
    uncapped, capped = fw.power_distribution(60000, 20000, 0, 0)
    assert uncapped * fw.PWM_MAX == pytest.approx([50000, 50000, 70000, 70000])
    assert capped * fw.PWM_MAX == pytest.approx([45535, 45535, 65535, 65535])
    # the roll torque survives the cap (the differences are kept), the thrust pays for it
    assert np.diff(capped * fw.PWM_MAX)[1] == pytest.approx(20000)


def test_force_torque_mixing_by_hand_gives_the_wrench_and_clips_negative_forces():
    p = cf.DEFAULT_PARAMETERS
    kt = p.thrust_coefficient
    tau = np.array([1e-3, -2e-3, 1e-4])
    raw, capped = fw.power_distribution_force_torque(0.3, tau)
    assert cf.mixer() @ raw == pytest.approx([0.3, *tau], rel=1e-12)
    arm = p.arm_length / np.sqrt(2)
    assert raw[0] * kt == pytest.approx(0.075 - 0.25e-3 / arm + 0.5e-3 / arm
                                        + 0.25e-4 / p.torque_to_thrust)
    assert np.array_equal(capped, raw)                      # all within [0, 1]: unchanged
    raw, capped = fw.power_distribution_force_torque(0.05, [0.004, 0.0, 0.0])
    assert raw[0] < 0 and raw[1] < 0 and capped[0] == capped[1] == 0.0
    assert capped[2:] == pytest.approx(raw[2:])


def test_unit_mapping():
    assert fw.hover_counts() == pytest.approx(cf.hover_input()[0] * 65535)
    assert round(fw.hover_counts()) == 29491
    assert fw.counts_per_newton() * cf.MASS * cf.GRAVITY == pytest.approx(fw.hover_counts())
    assert round(fw.counts_per_newton()) == 111340


# ---------------------------------------------------------------------------- PID
def test_pid_terms_by_hand():
    pid = fw.PID(kp=2.0, ki=10.0, kd=0.5, dt=0.1, i_limit=0.15, output_limit=3.0)
    # first call: no derivative (previous measurement = this one); integral 1 * 0.1
    assert pid.update(1.0, 0.0) == pytest.approx(2.0 + 10.0 * 0.1)
    # D on the measurement: measured 0 -> 0.2 gives -0.5 * 0.2 / 0.1 = -1; integral clamps at 0.15
    assert pid.update(1.0, 0.2) == pytest.approx(2.0 * 0.8 - 1.0 + 10.0 * 0.15)
    assert pid.update(100.0, 0.2) == 3.0                     # output limit
    # a setpoint jump alone does not kick the derivative
    quiet = fw.PID(kp=0.0, ki=0.0, kd=1.0, dt=0.01)
    quiet.update(0.0, 1.0)
    assert quiet.update(50.0, 1.0) == 0.0
    yaw = fw.PID(kp=1.0, ki=0.0, kd=0.0, dt=0.01, angle=True)
    assert yaw.update(170.0, -170.0) == pytest.approx(-20.0)  # the short way round


def test_euler_degrees_of_known_rotations():
    assert fw.euler_degrees(cf.axis_angle_to_quat([1, 0, 0], np.radians(90))) == \
        pytest.approx([90, 0, 0])
    assert fw.euler_degrees(cf.axis_angle_to_quat([0, 1, 0], np.radians(-20))) == \
        pytest.approx([0, -20, 0])
    assert fw.euler_degrees(cf.axis_angle_to_quat([0, 0, 1], np.radians(45))) == \
        pytest.approx([0, 0, 45])


def test_pid_position_loop_runs_at_100_hz_and_attitude_at_500_hz():
    ctrl = fw.CascadedPID(0.002)
    sp = fw.Setpoint([0.0, 0.0, 1.0])
    thrusts, rolls = [], []
    for k in range(11):
        est = cf.hover_state([0.0, 0.0, 1.0 - 0.001 * k])
        est[3:7] = cf.axis_angle_to_quat([1, 0, 0], np.radians(0.1 * k))
        uncapped, _ = ctrl(est, sp)
        thrusts.append(ctrl.thrust)
        rolls.append(uncapped[2] - uncapped[0])          # left minus right: the roll command
    changes = [k for k in range(1, 11) if thrusts[k] != thrusts[k - 1]]
    assert changes == [5, 10]
    assert all(rolls[k] != rolls[k - 1] for k in range(1, 11))
    # a tilt to the right side up (positive roll) gets a negative roll torque
    assert rolls[-1] < 0


#: The model with first-order motors (20 ms), no delay, no noise, no mismatch.
LAGGED = PlantConditions(motor_time_constant=0.02)


@pytest.mark.parametrize("kind", ["pid", "mellinger", "brescianini"])
def test_firmware_controllers_hover_stably_at_the_setpoint_with_motor_lag(kind):
    target = qx.HoverReference((0.0, 0.0, 1.0))
    res = bl.fly(bl.make(kind), cf.hover_state([0.05, -0.04, 0.95]), target, 3.0, 0.002,
                 conditions=LAGGED)
    row = bl.flight_metrics(res)
    assert row["crash"] == "no"
    err = np.linalg.norm(res.positions - target.position, axis=1)
    assert err[0] == pytest.approx(np.sqrt(0.05**2 + 0.04**2 + 0.05**2))
    assert np.max(err[-250:]) < 0.01             # settled within 1 cm for the last 0.5 s
    assert np.max(np.abs(res.states[-250:, 7:10])) < 0.02
    assert row["u_violation"] == 0.0 and row["outside_pct"] == 0.0


def test_pid_rate_loop_limit_cycles_on_the_bare_model():
    """No motor lag: the rate D term's discrete loop gain is above 1 (firmware.py)."""
    x0 = cf.hover_state([0.0, 0.0, 1.0])
    x0[3:7] = cf.axis_angle_to_quat([1, 0, 0], np.radians(1.0))
    res = bl.fly(bl.make("pid"), x0, qx.HoverReference((0.0, 0.0, 1.0)), 0.2, 0.002,
                 conditions=NOMINAL)
    roll = res.commands[:12, 2] - res.commands[:12, 0]      # left minus right motor
    assert np.all(np.sign(roll[1:]) == -np.sign(roll[:-1]))  # alternating every step,
    assert abs(roll[10]) > 5 * abs(roll[2])                  # growing,
    assert bl.flight_metrics(res)["u_violation"] > 0.05     # until the motors saturate
    lagged = bl.fly(bl.make("pid"), x0, qx.HoverReference((0.0, 0.0, 1.0)), 0.2, 0.002,
                    conditions=LAGGED)
    roll = lagged.commands[:, 2] - lagged.commands[:, 0]
    assert np.mean(np.sign(roll[1:]) != np.sign(roll[:-1])) < 0.1


def test_mellinger_zeroes_its_command_when_the_thrust_points_down():
    ctrl = fw.Mellinger()
    ctrl.i_pos[:] = 0.1
    est = cf.hover_state([0.0, 0.0, 1.0])
    est[3:7] = cf.axis_angle_to_quat([1, 0, 0], np.radians(120))   # thrust axis below level
    uncapped, capped = ctrl(est, fw.Setpoint([0.0, 0.0, 1.0]))
    assert np.all(uncapped < 0) and np.all(uncapped == uncapped[0])   # no moments, T < 0
    assert np.all(capped == 0.0) and np.all(ctrl.i_pos == 0.0)        # clipped, reset


# -------------------------------------------------------------------------- plant
def test_plant_parameters_and_conditions():
    p = HARDER.parameters()
    assert p.mass == pytest.approx(cf.MASS * 1.03)
    assert p.inertia == pytest.approx(cf.INERTIA * 1.05)
    with pytest.raises(ValueError, match="delay: must be a number >= 0, got -0.1"):
        PlantConditions(delay=-0.1)
    with pytest.raises(ValueError, match="mocap_rate"):
        PlantConditions(mocap_rate=0.0)


def test_plant_delay_and_motor_lag_exactly():
    up = np.full(4, 0.6)
    delayed = Plant(cf.hover_state([0, 0, 1]), PlantConditions(delay=0.004))
    seen = []
    for _ in range(4):
        delayed.step(up, 0.002)
        seen.append(delayed.motors.copy())
    hover = cf.hover_input()
    # issued at t = 0: the motors get it at 4 ms, i.e. during the third 2 ms step
    assert np.all(seen[0] == hover) and np.all(seen[1] == hover)
    assert np.all(seen[2] == up) and np.all(seen[3] == up)
    lag = Plant(cf.hover_state([0, 0, 1]), PlantConditions(motor_time_constant=0.03))
    for _ in range(10):
        lag.step(up, 0.002)
    assert lag.motors == pytest.approx(up + (hover - up) * np.exp(-0.02 / 0.03), rel=1e-12)
    assert np.all(Plant(cf.hover_state(), NOMINAL).step(np.full(4, 1.7), 0.002)[9] > 0)


def test_plant_estimates_are_seeded_and_updated_at_the_mocap_rate():
    def estimates(seed, conditions=HARDER, n=12):
        plant = Plant(cf.hover_state([0, 0, 1]), conditions, seed=seed)
        out = []
        for _ in range(n):
            out.append(plant.estimate())
            plant.step(cf.hover_input(), 0.002)
        return np.array(out), plant.x
    a, xa = estimates(7)
    b, xb = estimates(7)
    c, _ = estimates(8)
    assert np.array_equal(a, b) and np.array_equal(xa, xb)     # reproducible
    assert not np.allclose(a, c)                                 # the seed matters
    # position noise only: a new sample every fifth estimate at 500 Hz (100 Hz mocap)
    noisy_p = PlantConditions(mocap_rate=100.0, position_noise=1e-3)
    p, _ = estimates(1, noisy_p)
    new = [k for k in range(1, 12) if not np.allclose(p[k, 0:3], p[k - 1, 0:3], atol=1e-12)]
    assert new == [5, 10]
    assert 0 < np.max(np.abs(p[:, 0:3] - [0, 0, 1])) < 5e-3
    # no estimation: the true state
    exact = Plant(cf.hover_state([0, 0, 1]), NOMINAL)
    assert np.array_equal(exact.estimate(), exact.x)


# ------------------------------------------------------------------- experiments
def test_recovery_rows_mpc_within_limits_firmware_clipping_mellinger_crashes():
    rows, results, _ = bl.attitude_recovery(90.0, duration=0.6,
                                            controllers=("tinympc", "pid", "mellinger"))
    mpc, pid, mel = rows
    assert [r["controller"] for r in rows] == ["TinyMPC", "PID (firmware)",
                                               "Mellinger (firmware)"]
    assert mpc["crash"] == "no" and mpc["u_violation"] == 0.0 and mpc["outside_pct"] == 0.0
    assert mpc["not_solved"] == 0 and mpc["polished"] == mpc["steps"] == 300
    assert mpc["mpc_u_violation"] <= 1e-9
    # PID commands beyond the limits before the firmware's cap clips them
    assert pid["u_violation"] > 0.05 and pid["outside_pct"] > 0
    assert np.all((results[1].applied >= 0) & (results[1].applied <= 1))
    assert mpc["max_err_m"] < pid["max_err_m"]
    # Mellinger: the thrust axis is level, the firmware zeroes the command, the drone falls
    assert mel["crash"].endswith("lost, 1 m off") and mel["crashed_bool"]
    assert len(results[2].commands) < 300 and mel["outside_pct"] == 100.0
    assert "iters_mean" not in pid and "not_solved" not in mel
    text = qx.markdown_table(rows, bl.FLIGHT_COLUMNS)
    assert text.splitlines()[3].startswith("| PID (firmware) | no |")


def test_fast_figure_eight_mpc_iterations_and_limits_short():
    rows, results, _ = bl.figure_eight("fast", duration=0.3, controllers=("tinympc",))
    row, res = rows[0], results[0]
    assert row["crash"] == "no" and row["u_violation"] == 0.0
    # warm-started steps stay short (the full runs' counts per seed: docs/experiments.md, 4a)
    assert row["iters_max_warm"] <= 10 and row["iters_max_warm"] == np.max(res.iterations[1:])
    assert row["saturated_pct"] > 0                 # the catch-up does reach the limits


def test_make_refuses_unknown_controllers():
    with pytest.raises(ValueError, match="controllers: unknown controller 'indi'"):
        bl.make("indi")


def test_the_default_demo_is_the_baseline_recovery(capsys):
    from tinympc import demos
    from tinympc.__main__ import main
    assert demos.DEFAULT == "attitude-recovery-baselines"
    assert main(["demo", "--list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("attitude-recovery-baselines") and lines[0].endswith("(default)")
    names = [line.split()[0] for line in lines]
    assert {"figure-eight-baselines", "obstacle-baselines", "figure-eight"} <= set(names)


# ------------------------------------------------------- TinyMPC with motor lag
def test_motor_linearization_blocks_and_its_fast_motor_limit():
    dt, tc = 0.01, 0.03
    A, B = cf.motor_linearization(dt, tc)
    a = np.exp(-dt / tc)
    assert A.shape == (16, 16) and B.shape == (16, 4)
    assert np.allclose(A[12:, 12:], a * np.eye(4)) and np.allclose(B[12:], (1 - a) * np.eye(4))
    assert np.allclose(A[12:, :12], 0.0)
    A12, B12 = cf.hover_linearization(dt)
    assert np.allclose(A[:12, :12], A12, atol=1e-12)
    # motors much faster than the period: the command acts at once, as in the 12-state model
    Af, Bf = cf.motor_linearization(dt, 1e-6)
    assert np.max(np.abs(Bf[:12] - B12)) < 1e-3 * np.max(np.abs(B12))
    with pytest.raises(ValueError, match="time_constant: must be a positive number"):
        cf.motor_linearization(dt, 0.0)


def test_motor_linearization_predicts_the_plant_with_motor_lag():
    dt, tc = 0.01, 0.03
    A, B = cf.motor_linearization(dt, tc)
    plant = Plant(cf.hover_state([0, 0, 1]), PlantConditions(motor_time_constant=tc))
    du = 1e-3 * np.array([1.0, -0.5, 0.3, 0.2])
    x0 = cf.to_error_state(plant.x)
    z = np.concatenate([x0, np.zeros(4)])
    for _ in range(5):
        plant.step(cf.hover_input() + du, dt)
        z = A @ z + B @ du
    assert np.allclose(z[12:], plant.motors - cf.hover_input(), atol=1e-12)
    true, linear = cf.to_error_state(plant.x) - x0, z[:12] - x0
    assert np.max(np.abs(true)) > 1e-4                   # it did move
    assert np.max(np.abs(linear - true)) < 1e-3 * np.max(np.abs(true))


def test_motor_aware_controller_predicts_its_motors_from_its_commands():
    from tinympc.experiments import crazyflie as ex
    ctrl = bl.make("tinympc-motors", dt=0.002, N=15)
    inner = ctrl.inner
    assert isinstance(inner, ex.MotorAwareController) and inner.problem.n == 16
    est = cf.hover_state([0.1, 0.0, 1.0])
    ref = qx.HoverReference((0.0, 0.0, 1.0))
    motors = np.zeros(4)
    for k in range(3):
        u, applied, info = ctrl(est, 0.002 * k, ref)
        du = u - cf.hover_input()
        motors = inner.decay * motors + (1 - inner.decay) * du
        assert info.status == "solved" and np.all((u >= 0) & (u <= 1))
    assert inner.motors == pytest.approx(motors, abs=1e-15)
    assert inner.augment(np.ones(12))[12:] == pytest.approx(motors)
