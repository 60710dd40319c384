"""Linear time-varying MPC around an optimal periodic cycle, solved with OSQP.

What it solves, at every ``dt_fine`` seconds (default 0.1 s)
------------------------------------------------------------
Over a horizon of ``horizon_s`` (default 10 s) split into ``n_fine`` short
stages of ``dt_fine`` and coarse stages of ``dt_coarse`` (move blocking: fine
where the input is applied, coarse further out), a QP in scaled variables:

- dynamics ``x[k+1] = A_k x[k] + B_k u[k] + c_k``: the RK4 discretization of the
  model (smooth spin sign, ``magnus_mpc.model``) over the stage with the input
  held, and its Jacobians by CasADi's AD -- no second copy of the equations.
  The linearization point is either the reference (``linearize_along =
  "reference"``) or the previous plan shifted by one solve (``"prediction"``; or
  ``"auto"``: the plan in turbulence, the reference in steady wind);
  the current estimate is always the first point. The solves switch to the plan
  while the actual spin is far from the reference's (``MPCConfig.linearize_spin_gap``:
  after a spin-drive failure, say).
- cost: tracking of the reference (state and input, weighted per second of
  stage), input-rate penalty, an economic term ``-w_econ * P`` with ``P =
  F_rw v_r`` linearized on the reel-out stages and scheduled by the estimated
  turbulence (zero in steady wind, where the reference is the optimum; see
  ``MPCConfig.econ_sigma_lo``), soft-constraint slacks (quadratic + linear), and a
  terminal cost ``x' P_N x`` from the periodic discrete Riccati recursion along
  the reference (seeded by ``control.dare`` at the cycle start).
- constraints: spec section 5 linearized -- altitude, rope speed (both sides),
  ABM-side rope force, speed ratio, rope length -- each tightened by a back-off
  and softened by one bounded slack per constraint type (an L-infinity
  penalty); hard input bounds (``F_rw >= 0``, spin limit) and input-rate limits.

The QP's sparsity pattern is fixed at construction (every block entry is
stored, zero or not) and updated in place with ``OSQP.update``, warm-started
from the shifted previous solution.

Cylinder drive
--------------
A real spin drive lags its command (first order, ``spin_drive_tau_s``) and
has an acceleration limit (``spin_drive_accel_max``). With a drive modelled,
the QP's spin input is the *actual* spin trajectory: its first stage starts
from the actual spin (predicted from the controller's own commands through the
drive model, corrected by ``Estimate.extra["w_cyl"]`` when an estimator provides
it: ``_read_spin``) and
its rate is bounded inside the drive's limit; between solves the command
inverts the drive so that the actual spin follows the plan's ramp, and the
winch force is computed at the spin the drive delivers. Measured on calm wind
with only the spin drive in the plant: 98.9 % of the reference's power against
65 % for an MPC blind to the drive.

Between solves (every ``dt_guard``, default 0.02 s)
---------------------------------------------------
The planned input is held, and an inter-sample guard built on the same model
(``magnus_mpc.control.winch``) raises or lowers the winch force just enough
to keep ``v_r`` inside its limits (the ABM's estimated rope speed, or the drum's
measured one when the estimate carries it and it is nearer a limit), lowers the
reel-out ceiling where the ABM could no longer stop before the rope-length limit
with the force the winch has (``MPCConfig.stop_check_s``), caps it at
the rope strength, and caps the spin at the speed-ratio limit; a damping term
on the drum's speed relative to the ABM's (``MPCConfig.drum_damping``) keeps the
elastic rope's mode from ringing. The reference sits on several limits at once
(full rope force, full reel-out speed, maximum rope length); the back-offs keep
the plan off them and the guard catches what happens between samples.

Failures
--------
Every OSQP status maps to an action: ``solved`` is accepted;
``solved inaccurate`` / ``maximum iterations reached`` / ``run time limit
reached`` are *degraded* and accepted only if the answer is finite and inside
the input bounds; anything else, or a non-finite or out-of-bound answer, is
rejected. A rejected solve falls back to the previous plan shifted in time
for at most ``max_shifted_solves`` solves, then to the baseline law until a
solve is accepted again; an unusable estimate (not finite, or at the winch) is
not solved on, and the shifted plan flies (or the command is held).
``MPCController.counts`` keeps the tally of both.
"""

from __future__ import annotations

import bisect
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
import osqp

from magnus_mpc.control.base import Command, running_mean
from magnus_mpc.control.baseline import BaselineController
from magnus_mpc.control.guard import WinchGuard
from magnus_mpc.control.qp import _SU, _SX, TrackingQP
from magnus_mpc.control.tracking import ReferenceTable, reverses_spin
from magnus_mpc.estimation.base import Estimate
from magnus_mpc.model import Model
from magnus_mpc.params import (
    Limits,
    SystemParams,
    _TomlMixin,
    argument_type_error,
    check_instance,
    check_range,
    check_types,
)
from magnus_mpc.site import WindProfile

__all__ = [
    "ACCEPTED",
    "DEGRADED",
    "LINEARIZE_ALONG",
    "OSQP_STATUS_ACTION",
    "MPCConfig",
    "MPCController",
    "MpcSolution",
]

ACCEPTED, DEGRADED, REJECTED = "accepted", "degraded", "rejected"
#: OSQP status value -> action.
OSQP_STATUS_ACTION: dict[int, str] = {
    int(osqp.SolverStatus.OSQP_SOLVED): ACCEPTED,
    int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE): DEGRADED,
    int(osqp.SolverStatus.OSQP_MAX_ITER_REACHED): DEGRADED,
    int(osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED): DEGRADED,
    int(osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE): REJECTED,
    int(osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE): REJECTED,
    int(osqp.SolverStatus.OSQP_DUAL_INFEASIBLE): REJECTED,
    int(osqp.SolverStatus.OSQP_DUAL_INFEASIBLE_INACCURATE): REJECTED,
    int(osqp.SolverStatus.OSQP_NON_CVX): REJECTED,
    int(osqp.SolverStatus.OSQP_SIGINT): REJECTED,
    int(osqp.SolverStatus.OSQP_UNSOLVED): REJECTED,
}

#: ``MPCConfig.linearize_along``'s values.
LINEARIZE_ALONG: tuple[str, ...] = ("auto", "reference", "prediction")

#: The drum damper's gain where ``MPCConfig.drum_damping`` is automatic, N s/m.
DRUM_DAMPING_N_S_M: float = 4500.0


def _interp(x: float, xp: list[float], fp: np.ndarray) -> float:
    """``np.interp`` at one point ``x`` on increasing ``xp`` (its arithmetic, step by step),
    without its call overhead."""
    if x != x:
        return x
    j = bisect.bisect_right(xp, x) - 1
    if j < 0:
        return float(fp[0])
    if j >= len(xp) - 1 or xp[j] == x:
        return float(fp[j])
    y0, y1 = float(fp[j]), float(fp[j + 1])
    slope = (y1 - y0) / (xp[j + 1] - xp[j])
    y = slope * (x - xp[j]) + y0
    if y != y:  # NaN one way: try the other (as np.interp does)
        y = slope * (x - xp[j + 1]) + y1
        if y != y and y0 == y1:
            y = y0
    return y






@dataclass(frozen=True)
class MPCConfig(_TomlMixin):
    """Settings of the MPC. Weights act on scaled deviations (state scales 10 m, 10 m,
    1 m/s, 1 m/s; input scales 10 kN, 5 rad/s) per second of stage.

    Attributes
    ----------
    horizon_s : float
        Prediction horizon, s.
    dt_fine : float
        Length of the first stages and the QP solve period, s.
    n_fine : int
        Number of fine stages.
    dt_coarse : float
        Length of the remaining stages, s. The default grid (10 stages of 0.1 s, then
        0.5 s: 28 stages over 10 s) against its neighbours, turbulent-10 with the full
        plant and the UKF, 600 s, seeds 0-9 (mean ratio to the reference; runs past the
        turbulent band): the default 0.895, 1 of 10; ``dt_coarse`` 1.0 (19 stages) 0.880,
        2; ``dt_coarse`` 0.25 (46 stages) 0.891, 3; ``n_fine`` 20 (36 stages) 0.894, 1;
        ``dt_fine`` 0.2 with ``n_fine`` 5 (solves at 5 Hz) 0.875, 6, up to 5.48 m/s and
        58.1 kN; the same with ``dt_coarse`` 1.0 0.841, 5.
    dt_guard : float
        Controller period (inter-sample guard rate), s; divides ``dt_fine``.
    q_position, q_velocity : float
        Tracking weights on position and velocity, dimensionless.
    r_force, r_spin : float
        Tracking weights on winch force and spin, dimensionless.
    rd_force, rd_spin : float
        Input-rate weights, dimensionless (on scaled change squared per second).
    w_econ : float
        Weight of the economic term, per 100 kW of power. Measured with an (unclipped)
        drum damping of 3000 on turbulent-10 (UKF, full plant, 400 s, seeds 0-4): 30 / 50 /
        80 gave 0.881 / 0.890 / 0.898 of the reference's power, the worst seed 0.844 /
        0.859 / 0.859; 120 with the clipped damping gave no more (0.882).
    econ_sigma_lo, econ_sigma_hi : float
        Turbulence schedule of the economic term, m/s: its weight is ``w_econ`` times
        ``clip((sigma - lo) / (hi - lo), 0, 1)`` with ``sigma`` the RMS deviation of the
        estimated wind from its running mean (window ``turbulence_window_s``). In steady
        wind the reference is the optimum and tracking it is best (a fixed ``w_econ = 30``
        cost 13-15 % of the calm cycle); in turbulence tracking a fixed cycle throws away
        what the gusts offer and the power term takes it (measured +10 % on turbulent-10).
        ``econ_sigma_hi = 0`` disables the schedule (full weight always).
    turbulence_window_s : float
        Time constant of the running wind mean and variance, s.
    econ_state_gradient : bool
        Keep the state part of the linearized power (``F dv_r/dx``); without it the term
        only rewards winch force in proportion to the planned rope speed.
    econ_reel_out_only : bool
        Apply the economic term only on stages where the reference reels out (``v_r >
        0``). Over the reel-in a myopic power term slows the return and lengthens the
        cycle (measured: -15 % of the calm cycle's power at ``w_econ = 30`` applied
        everywhere).
    terminal_weight : float
        Multiplier of the Riccati terminal cost (0 disables it).
    slack_quadratic, slack_linear : float
        Slack penalties on the scaled violation (squared, and linear).
    slack_max : float
        Upper bound of each scaled slack.
    backoff_z, backoff_v_r, backoff_F_r, backoff_omega, backoff_l_r : float
        Constraint tightening: m, m/s, N, dimensionless, m.
    F_rate_max : float
        Winch force rate limit, N/s.
    spin_rate_max : float
        Spin acceleration limit, rad/s^2.
    spin_bound : float
        Hard spin magnitude bound where the limits set none, rad/s.
    spin_floor_height_m, spin_floor_ramp_m, spin_floor_lookahead_s : float
        Near the ground the MPC plans and targets no negative spin when no reference
        reverses the spin (its lowest spin above -0.25 times its highest: the cycles of
        about 10 m/s and up). The lowest spin allowed is ``-spin_bound`` times
        ``clip((z_e - z_min - spin_floor_height_m) / spin_floor_ramp_m, 0, 1)``, with
        ``z_e = z + spin_floor_lookahead_s * min(v_z, 0)`` the estimated altitude a descent
        reaches in that time (m, m, s; ``spin_floor_ramp_m = inf``: no floor). A negative
        spin turns the Magnus lift down: in the 200-run campaign's 16 m/s, intensity 0.20,
        seed 1 run (the UKF's anemometer noise then at turbulent-10's) the QP, trading its
        soft rope-force and altitude rows, commanded -8 to -10.5 rad/s 40-50 m up to shed
        rope force and flew the ABM into the ground; with the noise scaled to the site,
        seed 3 without the floor falls from 148 m with -0.1 to -6 rad/s (and the spin went
        down to -61 rad/s at 14 m/s, seed 7, on a reference re-optimized with more
        altitude margin, not adopted). High up, the reel-in's negative spin is worth its
        power: a floor at 0 everywhere lowered turbulent-10 from 0.894 to 0.840.
    guard_gain : float
        Rope-speed guard gain, 1/s. With the model's 150 kg a gain of 5 turns 1 m/s of
        overspeed into only 750 N of extra brake, so the guard holds the reel-out limit
        loosely. A stiffer guard harvests more and holds the band less often
        (turbulent-10, full plant, UKF, 600 s, seeds 0-9, mean ratio to the reference;
        runs past the turbulent band): 5 gives 0.895, 1 of 10; 10 0.900, 4; 20 0.901, 4
        (every seed better than with 5). Seeds 10-19: 5 0.898, 3; 10 0.897, 6 (3 seeds
        better); 20 0.904, 2 (9 better). So over seeds 0-19: 5 0.896, 4 of 20; 10 0.899,
        10; 20 0.903, 6, but 4 of seeds 0-4 past the band. Along the prediction
        (``linearize_along``), seeds 0-9: 5 gives 0.913, 3; 10 0.921, 3; 20 0.925, 7; 20
        with ``guard_margin_per_sigma`` 0.1 0.908, 2; with 0.15 0.904, 3; and 10 over seeds
        10-19 0.924, 5 (0-19: 0.923, 8 of 20). The passes are gusts at the force cap (up
        to 4.97 m/s and 52.4 kN), where the gain no longer acts.
    guard_margin : float
        The guard holds ``v_r`` this far inside its limits, m/s.
    guard_margin_per_sigma : float
        Extra rope-speed margin of the guard per m/s of estimated turbulence
        (``turbulence_m_s``), dimensionless (m/s per m/s).
    force_margin_per_sigma : float
        Margin of the guard's rope-force cap below the rope strength per m/s of estimated
        turbulence, N s/m: the drive's lag and the drum's inertia let the tension overshoot
        the commanded force in gusts. Measured on turbulent-10 (UKF, seeds 0 and 2): 2000
        lowered the peak ABM-side force from 52.3 / 52.7 kN to 51.3 / 51.1 kN at no
        measurable cost in power (0.769 / 0.797 against 0.766 / 0.792 of the reference).
        The QP's force and rope-speed limits carry the same turbulence margins as the guard
        (a plan counting on force the guard denies lets the ABM run away in gusts);
        measured over seeds 0-4 that was neutral to slightly positive (mean 0.836 against
        0.827 of the reference, lowest rope speed better on two seeds, highest ~0.1 m/s
        worse on three).
        With the present controller (turbulent-10, UKF, full plant, 600 s) this margin is
        the power-versus-force trade: 2000 / 1500 / 1000 gave 0.888 / 0.897 / 0.901 of the
        reference's power (mean over seeds 0-4) at a peak ABM-side force of 51.4 / 51.5 /
        51.3 kN; over seeds 5-9, 2000 / 1000 gave 0.883 / 0.893 at 50.3 / 51.7 kN. 2000
        stays the default: 1000 breaks the 51 kN closed-loop limit on 7 of 10 seeds.
    speed_tracking : bool
        Between solves, set the winch force so that the rope speed follows the plan's
        (model inversion along the rope) instead of holding the planned force.
    speed_gain : float
        Gain of that rope-speed tracking, 1/s.
    linearize_along : str
        ``"reference"``, ``"prediction"`` or ``"auto"`` (see module doc). Along the
        prediction the plan is used only while it is fresh (the last solve accepted), else
        the reference: a stale plan, shifted again after each rejection, fed one rejected
        solve the next (turbulent-10, seed 0: 745 of 1200 solves rejected). Measured (full
        plant, UKF, turbulent-10, 600 s, seeds 0-9): 0.913 of the reference's power
        against 0.895, every seed better, but 3 of 10 runs past 4.5 m/s or 51 kN (by <=
        0.08 m/s, 0.12 kN) against 1 (by 0.23 m/s, 0.67 kN); seeds 0-19: 0.917 against
        0.896, 7 of 20 past (by <= 0.11 m/s, 0.12 kN) against 4; hence the reference by
        default. In steady wind the prediction can cost: calm at 12 m/s (full plant, true
        state, 600 s) 84.3 kW against 89.8 kW: in the cycle traced the plan shed its spin
        ~4 s before the reference's turnaround, stopped at 773 m and reeled out again to
        795 m before it reeled in (cycles of 118-120 s against 116 s). ``"auto"`` linearizes
        along the prediction while the estimated turbulence (``turbulence_m_s``) exceeds
        ``econ_sigma_lo``, where the economic term starts to pull the plan off the
        reference, and along the reference below it: the same 89.8 kW there, bit for bit
        the reference's run with the true state in steady wind, and on turbulent-10
        (seeds 0-19) 0.916 with 9 of 20 past the band (up to 4.77 m/s, 51.66 kN).
    linearize_spin_gap, linearize_spin_gap_exit : float
        Once the actual spin is more than ``linearize_spin_gap`` from the reference's
        (rad/s), and the winch is not watched as delivering less than asked
        (``MPCConfig.winch_shortfall_N``), the solves are linearized along the previous
        plan, in either ``linearize_along`` mode, until the gap is back within
        ``linearize_spin_gap_exit`` (rad/s). Far from the reference's spin its Jacobians
        are the wrong model: after a dead spin drive (fault matrix, 10 s) the QP, linearized
        at the reference's +28 rad/s, asked for -15 to -33 rad/s, and the ABM dived on it
        from 500 m to 42-159 m (8 seeds); along the plan it spins back up and holds its
        altitude. Turbulence without faults never opens the gap (at most 11.5 rad/s over
        600 s), so those runs are unchanged. ``inf`` disables the switch. Unlike
        ``linearize_along = "prediction"`` the switch keeps the plan after rejected solves
        too: the dead drive's solves are rejected one in two, and bounding the stale plan
        to ``max_shifted_solves`` cost 1.0 kW on two of four ``actuator-faults`` seeds
        (600 s) and took one to -6.52 m/s. It keeps the plan until the plan has run out
        (``horizon_s`` after its solve), and linearizes at the reference after that:
        past its end the shifted plan is its last state held. On it, turbulent-10 with
        the true state along the prediction (seed 8, 600 s) hit the iteration cap on
        every solve for 190 s and flew the baseline law down to 58 m (0.664 of the
        reference's power); bounded, it flies the MPC again 25 s after the first
        rejection (0.888, lowest point 184 m).
    spin_linearization_min : float
        Spin magnitude the solves linearize at where the linearization point's spin is
        nearer zero, rad/s, keeping its sign (0, the default: off). The model's smooth
        spin sign (``magnus_mpc.model``, ``tanh(w / 0.1 rad/s)``) makes the lift go as
        ``w tanh(w / eps)^2``, so at a reference's zero spin the Jacobian gives the spin no
        lift at all, where the exact model's lift grows linearly with it. On ``sheared``
        (MPC + UKF, 300 s, seeds 0, 1, 3) the QP then flipped the spin's sign every
        1.5 s in the reel-in below 300 m, with the UKF's vertical wind swinging +-3 m/s
        (its error 1.7-2.3 m/s RMS over 180-230 s); at 0.5 rad/s it does not (0.41-0.42
        m/s), and the runs make 86.1-86.7 kW against 84.3-85.1 kW, but seeds 0 and 1 pass
        the band's drum speed by 3 and 37 mm/s (seed 3 by 3 mm/s with or without it).
        Turbulent-10 (600 s, seeds 0-19): 0.896 of the reference as without it, 7 runs
        past the band against 4; calm, full plant, true state, 280 s: 0.922 against 0.928
        (model plant 1.002 either way). Hence off by default, and the option for a
        sheared site (``linearize_along = "prediction"`` fixes it too: its points are the
        plan's spins).
    max_iter : int
        OSQP iteration cap: bounds the solve time; a capped solve is used only if its
        primal residual is below ``degraded_residual_max``, else the shifted plan takes over.
    degraded_residual_max : float
        Largest primal residual (scaled problem) of an accepted unconverged solve.
    eps_abs, eps_rel : float
        OSQP tolerances (scaled problem). 1e-3 (OSQP's own default) rather than 1e-4
        halves the iterations and cuts their tail: on turbulent-10 (model plant, perfect
        state, 275 s) median / p99 35 / 448 -> 20 / 183, OSQP's p99 4.9 -> 1.9 ms; with the
        UKF and the full plant (600 s, seed 0) 40 / 865 -> 20 / 135. The power did not
        suffer: turbulent-10 (UKF, full plant, 600 s) 0.888 / 0.883 -> 0.886 / 0.890 of the
        reference over seeds 0-4 / 5-9, the drum within [-6.5, 4.5] m/s and the rope
        force within 51 kN on all ten seeds (1e-4: seed 3 at 4.77 m/s and 51.4 kN); calm
        0.996 -> 1.002 (model plant) and 0.919 -> 0.928 (full plant), perfect state,
        280 s. 3e-4 gave 0.888 over ten seeds with one seed at 4.92 m/s and 52.4 kN.
    time_limit_s : float
        OSQP time limit per solve, s (0 = none).
    max_shifted_solves : int
        Consecutive rejected solves bridged with the shifted plan before the baseline law.
    sync_behind_s, sync_ahead_s : float
        Reference synchronization window (see ``magnus_mpc.control.tracking``), s.
    spin_drive_tau_s : float
        Time constant of the cylinder's spin drive the controller assumes, s (0: an ideal
        drive, the spin is the command). With a drive, the controller keeps the actual spin
        (predicted from its own commands through this first-order response, corrected by
        ``Estimate.extra["w_cyl"]`` when an estimator provides it: see
        ``spin_reading_gain``); the QP's spin input is
        the actual spin trajectory, its first stage starts from the actual spin and its rate
        is bounded by ``spin_drive_accel_max``, and between solves the command inverts the
        drive so that the actual spin follows the plan (see ``SpinDriveModel.command``).
    spin_drive_accel_max : float
        Spin acceleration limit of that drive, rad/s^2; the QP's spin rate is bounded at
        ``spin_drive_margin`` times it.
    spin_drive_margin : float
        Fraction of ``spin_drive_accel_max`` the plan may use (the rest is for the drive's
        first-order transients), dimensionless.
    spin_reading_gain : float
        Weight of the tachometer's reading (``Estimate.extra["w_cyl"]``) against the drive
        model's prediction of the actual spin, each control step, dimensionless in (0, 1]
        (1: the reading replaces the prediction). Measured (UKF, full plant): on the fault
        matrix's ``tachometer.noise`` row (20x the noise for 30 s) 1.0 lets the reel-in
        overrun -6 m/s by 0.145 m/s (0.011 without the fault), 0.5 and 0.2 by nothing; on
        turbulent-10 (600 s, seeds 0-9) 0.5 gave 0.881 of the reference's power against
        0.888 with 1.0 (the filtered spin lags the drive). Lower it for a noisy tachometer.
    spin_innovation_std : float
        Expected RMS of the tachometer's innovation (a new sample minus the assumed spin),
        rad/s; 0 (default) turns the adaptation off. When the running RMS ``s`` of the
        innovations (an exponential average over ~10 samples) exceeds it, the reading's
        weight is scaled by ``(spin_innovation_std / s)^2``: a tachometer gone noisy is
        leaned on less, a sane one exactly as with ``spin_reading_gain``. Measured
        (UKF, full plant): the innovation RMS is 0.20 rad/s in turbulent-10 (p99 0.42)
        and 1.5 rad/s under the fault matrix's 20x tachometer noise. At 0.3 the
        ``tachometer.noise`` row overran by 0.038 m/s (twin 0.011) and none of six seeds
        of it was worse than its twin (1 of 6 with the default, 1 of 6 at 0.4, 0 of 6
        with ``spin_reading_gain = 0.5``); on turbulent-10 (600 s, seeds 0-9) 0.889 of
        the reference's power against 0.888, but seed 0 then met a gust at 4.60 m/s and
        51.4 kN (the default: no seed past the limits), and the ``spin_drive.failure``
        row overran the reel-in by 1.5 m/s (the default: not at all): it cannot tell a
        noisy tachometer from a drive that no longer follows its model, and there too it
        leans on the model. Off by default. The average takes a new
        sample when ``Estimate.extra["w_cyl_t"]`` changes (every control step without
        it); the blend itself acts every control step, so a sample read on 2-3 steps
        weighs more than the gain.
    drum_damping : float or None
        Damping of the drum-rope-ABM mode, N s/m; ``None`` (the default): automatic,
        ``DRUM_DAMPING_N_S_M`` (4500) unless the stack knows the plant has no such mode
        (``magnus_mpc.cli.stack``: no elastic rope or no drum inertia, where it is 0);
        ``effective_drum_damping`` is the value used. Between solves the winch force gains
        ``drum_damping * (v_d - v_ref)``, with ``v_d`` the drum's measured rope speed
        (``Estimate.extra["v_d"]``) and ``v_ref`` the ABM's estimated rope speed clipped
        to the guard's rope-speed band (so the damper never drags the drum past a limit
        the ABM overshoots). The elastic rope and the drum's inertia form a lightly damped
        mode (period ~0.5-0.9 s); a gust excites it, the tension surges past the motor's
        force and the drum overspeeds. The term is added after the rope-strength cap
        (zero on average, it must not be clipped one-sided); without a drum reading it is
        off. Measured on turbulent-10 (UKF, full plant, 400 s, seeds 0-4): 0 / 3000 / 4500
        gave 0.856 / 0.887 / 0.884 of the reference's power, drum speed [-7.35, 5.41] /
        [-6.14, 4.67] / [-6.13, 4.52] m/s, peak ABM-side force 52.2 / 50.9 / 50.8 kN;
        unclipped, 6000 and more destabilized the loop (the estimate's lag).
    damping_fix_age_s, damping_lowpass_s : float
        While the estimate's velocity fix (``Estimate.extra["velocity_fix_age_s"]``, the
        UKF's last GNSS velocity) is older than ``damping_fix_age_s`` (s; ``inf`` = never),
        the damper's ``v_ref`` is the drum's speed low-passed over ``damping_lowpass_s``
        (s, > 0; first order) instead of the dead-reckoned rope speed. In the fault
        matrix's 10 s GNSS dropout the estimate's rope speed drifted 1 m/s off, the damper
        braked up to 7.1 kN on top of the force cap and the ABM-side force reached 53.3 kN;
        with the low-passed drum speed the row equals its no-fault twin. With a fresh fix
        (every nominal run) nothing changes.
    winch_shortfall_N, winch_shortfall_s : float
        Winch-capability watch, N and s: when the load cell (``Estimate.extra["F_winch"]``)
        reads more than ``winch_shortfall_N`` below the commanded force for
        ``winch_shortfall_s``, the winch cannot deliver what it is asked (a drive fault, a
        force cap); the inner loop then caps its force at what the load cell reads and
        sheds spin so that the pull fits (the rope-speed guard's spin cut), instead of
        letting the ABM run out. The drive's lag and the drum's inertia make the tension
        trail a force ramp by ~3 kN for a fraction of a second, hence the margin and the
        delay. Once watched, the cap follows the load cell down only after the same
        ``winch_shortfall_s`` of shortfall, and not while the rope-length stop acts (a
        decelerating drum takes tension from the rope: read at once, as before, the cap
        ratcheted down to 0.5 kN in the fault matrix's force-cap row while the ABM
        stopped, from where it climbs back at ``winch_recovery_N_s``). A capacity that
        falls further while the stop acts is followed once it releases.
        ``winch_shortfall_N = 0`` turns the watch off. Measured on the fault matrix's
        ``winch.force_cap`` row (20 kN for 20 s): the rope overran 800 m by 22.7 m instead
        of 67.7 m (26.2 m with the refined spin cut of ``RopeForceSolver``; 0 with the
        rope-length stop, ``stop_check_s``); the drum's 11.3 m/s overspeed (11.5) in the
        first 0.3 s after the motor drops from 47 to 20 kN is the drum's own (no force is
        left to brake it). A plan bounded at the watched force instead overran by 99.9 m
        (the plan then keeps its spin and the inner loop has nothing to cut). On
        turbulent-10 (UKF, 600 s, seeds 0-4) it never triggers.
    stop_check_s : float
        Rope-length stop, s (0 = off): within this much reel-out of ``l_r_max -
        backoff_l_r`` the inner loop integrates how far the ABM would still pay out if the
        winch braked now at its cap (the watched one under a winch fault) while the spin
        is shed at the drive's limit, and lowers its reel-out speed ceiling so that it
        stops within half the room left; where even that only just stops it before
        ``l_r_max - backoff_l_r / 4`` it brakes at the cap and sheds the spin at once
        (``Command.info["rope_stop"]``: 1 ceiling, 2 brake; the brake keeps the spin floor
        and leaves the drum damper out). Without a modelled spin drive (the spin follows
        its command at once, as on the bare model) the brake stops the model's ABM within
        one guard step and no harder: at the cap with only the spin that needs shed, or
        below the cap at the full spin. Braking at the cap with the lift gone threw the
        bare model's ABM back at up to -18 m/s (turbulent-10, MPC + UKF, seed 0; -6.45 m/s
        at worst over 600 s, seeds 0 and 1, since). At most 60 s. The QP's rope-length bound
        assumes the full winch force; this holds the limit when the winch has less.
        Measured: the fault matrix's ``winch.force_cap`` row 0.0 m past 800 m (26.2 m
        before the stop, 27.8 m with it off; the knowing controller of
        ``tests/test_fault_matrix.py`` stays at 736.5 m); turbulent-10 (UKF, 600 s)
        seeds 0-4 0.8976 / 0.8974 / 0.8942 / 0.9025 / 0.8751 of the reference (without:
        0.8976 / 0.8961 / 0.8942 / 0.9051 / 0.8788), rope at most 799.4 m (without:
        802.2 m, seed 4), the ceiling binding 0-1.8 s and the brake 0-0.44 s per run;
        calm, model plant: 1.0022 (1.0019); the power curve's MPC runs (4-20 m/s) the same
        except 16 m/s, 87.38 against 87.34 kW. Re-run after the brake kept the spin floor
        and the watch froze its drop as well as its timer: the row and seeds 0-4 the
        same.
    winch_recovery_N_s : float
        Rate at which the watched cap rises again once the load cell follows the command,
        N/s (it is dropped when it passes the rope-strength cap).
    reference_window_s : float
        Time constant of the running mean wind scale that picks the reference from a
        family (see ``MPCController``), s.
    reference_hysteresis : float
        A family member replaces the active one only if its wind scale is nearer the
        running mean by this fraction of the gap between them, dimensionless.
    first_state_stage : int
        First stage whose state-only constraints (altitude, rope speed, rope length) enter
        the QP. Within the first ``dt_fine`` seconds the fast aerodynamic mode makes the
        linear prediction of ``v_r`` least accurate, and constraining it there fights the
        model error (the inter-sample guard holds ``v_r`` instead).
    """

    horizon_s: float = 10.0
    dt_fine: float = 0.1
    n_fine: int = 10
    dt_coarse: float = 0.5
    dt_guard: float = 0.02
    q_position: float = 1.0
    q_velocity: float = 1.0
    r_force: float = 0.1
    r_spin: float = 0.1
    rd_force: float = 0.05
    rd_spin: float = 0.05
    w_econ: float = 80.0
    econ_state_gradient: bool = True
    econ_sigma_lo: float = 0.25
    econ_sigma_hi: float = 0.75
    turbulence_window_s: float = 20.0
    econ_reel_out_only: bool = True
    terminal_weight: float = 1.0
    slack_quadratic: float = 1.0e3
    slack_linear: float = 1.0e2
    slack_max: float = 10.0
    backoff_z: float = 2.0
    backoff_v_r: float = 0.03
    backoff_F_r: float = 150.0
    backoff_omega: float = 0.1
    backoff_l_r: float = 2.0
    F_rate_max: float = 100_000.0
    spin_rate_max: float = 10.0
    spin_bound: float = 60.0
    spin_floor_height_m: float = 50.0
    spin_floor_ramp_m: float = 100.0
    spin_floor_lookahead_s: float = 3.0
    guard_gain: float = 5.0
    guard_margin: float = 0.02
    guard_margin_per_sigma: float = 0.0
    force_margin_per_sigma: float = 2000.0
    speed_tracking: bool = True
    speed_gain: float = 10.0
    linearize_along: str = "reference"
    linearize_spin_gap: float = 15.0
    linearize_spin_gap_exit: float = 5.0
    spin_linearization_min: float = 0.0
    max_iter: int = 1000
    degraded_residual_max: float = 1e-2
    eps_abs: float = 1e-3
    eps_rel: float = 1e-3
    time_limit_s: float = 0.0
    max_shifted_solves: int = 20
    sync_behind_s: float = 0.15
    sync_ahead_s: float = 3.0
    first_state_stage: int = 1
    spin_drive_tau_s: float = 0.0
    spin_drive_accel_max: float = 1.0e6
    spin_drive_margin: float = 0.9
    spin_reading_gain: float = 1.0
    spin_innovation_std: float = 0.0
    drum_damping: float | None = None
    damping_fix_age_s: float = 1.0
    damping_lowpass_s: float = 1.0
    winch_shortfall_N: float = 8000.0
    winch_shortfall_s: float = 0.5
    winch_recovery_N_s: float = 2000.0
    stop_check_s: float = 10.0
    reference_window_s: float = 60.0
    reference_hysteresis: float = 0.25

    def __post_init__(self) -> None:
        o = "MPCConfig"
        check_types(self)
        check_range(o, "horizon_s", self.horizon_s, 0.0, 600.0, lo_open=True)
        check_range(o, "dt_fine", self.dt_fine, 0.0, 5.0, lo_open=True)
        check_range(o, "n_fine", self.n_fine, 1, 1000)
        check_range(o, "dt_coarse", self.dt_coarse, self.dt_fine, 10.0,
                    bound=f"dt_fine = {self.dt_fine:g} s")
        check_range(o, "dt_guard", self.dt_guard, 0.0, self.dt_fine, lo_open=True,
                    bound=f"dt_fine = {self.dt_fine:g} s")
        ratio = self.dt_fine / self.dt_guard
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(f"MPCConfig.dt_guard = {self.dt_guard} must divide "
                             f"dt_fine = {self.dt_fine}")
        if self.n_fine * self.dt_fine > self.horizon_s + 1e-9:
            raise ValueError(f"MPCConfig: n_fine * dt_fine = {self.n_fine * self.dt_fine} s "
                             f"exceeds horizon_s = {self.horizon_s} s")
        for name in ("q_position", "q_velocity", "r_force", "r_spin", "rd_force", "rd_spin",
                     "w_econ", "terminal_weight", "slack_quadratic", "slack_linear",
                     "backoff_z", "backoff_v_r", "backoff_F_r", "backoff_omega", "backoff_l_r",
                     "guard_margin", "time_limit_s", "sync_behind_s",
                     "guard_margin_per_sigma", "force_margin_per_sigma",
                     "winch_shortfall_N", "winch_shortfall_s", "winch_recovery_N_s"):
            check_range(o, name, getattr(self, name), 0.0, 1e12)
        check_range(o, "stop_check_s", self.stop_check_s, 0.0, 60.0)
        if self.drum_damping is not None:
            check_range(o, "drum_damping", self.drum_damping, 0.0, 1e12)
        check_range(o, "damping_fix_age_s", self.damping_fix_age_s, 0.0, math.inf,
                    allow_inf=True)
        check_range(o, "damping_lowpass_s", self.damping_lowpass_s, 0.0, 1e4, lo_open=True)
        check_range(o, "reference_window_s", self.reference_window_s, 0.0, 1e5, lo_open=True)
        check_range(o, "reference_hysteresis", self.reference_hysteresis, 0.0, 0.5)
        check_range(o, "r_force", self.r_force, 0.0, 1e12, lo_open=True)
        check_range(o, "r_spin", self.r_spin, 0.0, 1e12, lo_open=True)
        check_range(o, "slack_max", self.slack_max, 0.0, 1e6, lo_open=True)
        check_range(o, "F_rate_max", self.F_rate_max, 0.0, 1e9, lo_open=True)
        check_range(o, "spin_rate_max", self.spin_rate_max, 0.0, 1e6, lo_open=True)
        check_range(o, "spin_bound", self.spin_bound, 0.0, 1e4, lo_open=True)
        check_range(o, "spin_floor_height_m", self.spin_floor_height_m, -1e4, 1e4)
        check_range(o, "spin_floor_ramp_m", self.spin_floor_ramp_m, 0.0, math.inf,
                    lo_open=True, allow_inf=True)
        check_range(o, "spin_floor_lookahead_s", self.spin_floor_lookahead_s, 0.0, 1e3)
        check_range(o, "guard_gain", self.guard_gain, 0.0, 1e3, lo_open=True)
        check_range(o, "speed_gain", self.speed_gain, 0.0, 1e3)
        check_range(o, "max_iter", self.max_iter, 1, 1_000_000)
        check_range(o, "eps_abs", self.eps_abs, 0.0, 1.0, lo_open=True)
        check_range(o, "eps_rel", self.eps_rel, 0.0, 1.0)
        check_range(o, "degraded_residual_max", self.degraded_residual_max, 0.0, 1e6,
                    lo_open=True)
        check_range(o, "max_shifted_solves", self.max_shifted_solves, 0, 1000)
        check_range(o, "sync_ahead_s", self.sync_ahead_s, 0.0, 1e4, lo_open=True)
        check_range(o, "first_state_stage", self.first_state_stage, 1, self.n_fine,
                    bound=f"n_fine = {self.n_fine}")
        check_range(o, "econ_sigma_lo", self.econ_sigma_lo, 0.0, 100.0)
        if self.econ_sigma_hi != 0.0:
            check_range(o, "econ_sigma_hi", self.econ_sigma_hi, self.econ_sigma_lo, 100.0,
                        lo_open=True, bound=f"econ_sigma_lo = {self.econ_sigma_lo:g} m/s")
        check_range(o, "turbulence_window_s", self.turbulence_window_s, 0.0, 1e5,
                    lo_open=True)
        check_range(o, "spin_drive_tau_s", self.spin_drive_tau_s, 0.0, 10.0)
        check_range(o, "spin_drive_accel_max", self.spin_drive_accel_max, 0.0, 1e6,
                    lo_open=True)
        check_range(o, "spin_drive_margin", self.spin_drive_margin, 0.0, 1.0, lo_open=True)
        check_range(o, "spin_reading_gain", self.spin_reading_gain, 0.0, 1.0, lo_open=True)
        check_range(o, "spin_innovation_std", self.spin_innovation_std, 0.0, 100.0)
        check_range(o, "spin_linearization_min", self.spin_linearization_min, 0.0, 10.0)
        check_range(o, "linearize_spin_gap_exit", self.linearize_spin_gap_exit, 0.0,
                    math.inf, allow_inf=True)
        check_range(o, "linearize_spin_gap", self.linearize_spin_gap,
                    self.linearize_spin_gap_exit, math.inf, allow_inf=True)
        if self.linearize_along not in LINEARIZE_ALONG:
            raise ValueError(f"MPCConfig.linearize_along = {self.linearize_along!r} must be "
                             "'auto', 'reference' or 'prediction'")

    @property
    def effective_drum_damping(self) -> float:
        """``drum_damping``, or ``DRUM_DAMPING_N_S_M`` where it is automatic, N s/m."""
        return DRUM_DAMPING_N_S_M if self.drum_damping is None else float(self.drum_damping)

    @property
    def has_spin_drive(self) -> bool:
        """Whether the controller models a lagging spin drive."""
        return self.spin_drive_tau_s > 0.0

    @property
    def plan_spin_rate_max(self) -> float:
        """Bound of the QP's spin rate, rad/s^2."""
        if self.has_spin_drive:
            return min(self.spin_rate_max, self.spin_drive_margin * self.spin_drive_accel_max)
        return self.spin_rate_max

    @property
    def stage_dts(self) -> np.ndarray:
        """Length of each stage, s."""
        rest = self.horizon_s - self.n_fine * self.dt_fine
        n_coarse = max(math.ceil(rest / self.dt_coarse - 1e-9), 0)
        return np.array([self.dt_fine] * self.n_fine + [self.dt_coarse] * n_coarse)

    _toml_section = "mpc"  # from_toml / to_toml: the [mpc] table of a --config file

    def to_dict(self) -> dict[str, Any]:
        """Plain mapping of the fields (their own types: ``linearize_along`` a string,
        ``drum_damping`` possibly ``None``)."""
        return asdict(self)


@dataclass(frozen=True)
class MpcSolution:
    """Result of one MPC solve.

    Attributes
    ----------
    u : numpy.ndarray
        First input of the plan ``[F_rw, w_cyl]`` (N, rad/s), before the guard.
    status : str
        OSQP's status text, or the fallback taken (``shifted``, ``baseline``).
    action : str
        ``accepted``, ``degraded`` or ``rejected``.
    iterations : int
        OSQP iterations.
    solve_time_s : float
        Wall time of the whole solve (linearization, QP update and solve), s.
    slack_max : float
        Largest scaled slack (0 when every tightened constraint holds).
    predicted : numpy.ndarray
        Predicted states over the horizon, (N + 1, 4), SI units.
    tau : float
        Synchronized cycle time of the reference at the solve, s.
    """

    u: np.ndarray
    status: str
    action: str
    iterations: int
    solve_time_s: float
    slack_max: float
    predicted: np.ndarray
    tau: float
    plan_u: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 2)))




def _params_diff(cycle: SystemParams, model: SystemParams) -> str:
    """Each parameter that differs with both values: ``"m_abm (cycle 150.0, model 200.0)"``
    (SI units of the parameter)."""
    ours = model.to_dict()
    return "; ".join(f"{k} (cycle {v!r}, model {ours[k]!r})"
                     for k, v in cycle.to_dict().items() if ours[k] != v)


def _check_cycle(name: str, cycle: Any) -> None:
    """``TypeError`` unless ``cycle`` is a reference (``cycle_time_s`` and ``at(t)``)."""
    if not (hasattr(cycle, "cycle_time_s") and callable(getattr(cycle, "at", None))):
        raise argument_type_error(
            "MPCController", name, cycle, "a reference Cycle (magnus_mpc.cycle.Cycle, or "
            "anything with cycle_time_s, at(t) and params)", "load one with Cycle.load(path) "
            "or make one with magnus_mpc.control.reference_cache.tracking_reference()")


class MPCController:
    """LTV-MPC tracking a periodic reference cycle.

    Parameters
    ----------
    cycle
        The reference: ``magnus_mpc.cycle.Cycle`` (or anything with
        ``cycle_time_s``, ``at(t)`` and ``params``).
    model
        The controller's model; its parameters must equal the cycle's.
    limits
        The true operating limits the MPC enforces (default: spec section 5). Not the
        cycle's own: a tracking reference is optimized under tightened limits
        (``magnus_mpc.control.reference_cache``).
    config
        MPC settings.
    wind_profile
        Shape of the mean wind with altitude used to extrapolate the estimated
        wind along the predicted path (default: uniform).
    family
        Optional alternative references ``(wind_scale, cycle)``: cycles optimized for the
        mean wind ``wind_scale`` times ``wind_profile``'s (``cycle`` itself is scale 1).
        At each cycle wrap the controller switches to the member whose scale is nearest
        the running mean of ``|estimated wind| / profile speed at the ABM``
        (``MPCConfig.reference_window_s``, with ``reference_hysteresis``): a cycle made for
        10 m/s flown in a steady 9 or 11 m/s wind harvests ~20 % less than the cycle
        made for that wind (measured on the full plant, perfect state).

    Raises
    ------
    TypeError
        An argument of the wrong kind (no cycle, a mapping instead of ``MPCConfig``).
    ValueError
        A cycle made for other parameters than the model's, or a horizon longer than it.
    """

    def __init__(
        self,
        cycle: Any,
        model: Model | None = None,
        limits: Limits | None = None,
        config: MPCConfig | None = None,
        wind_profile: WindProfile | None = None,
        family: Sequence[tuple[float, Any]] = (),
    ) -> None:
        _check_cycle("cycle", cycle)
        for name, value, cls in (("model", model, Model), ("limits", limits, Limits),
                                 ("config", config, MPCConfig),
                                 ("wind_profile", wind_profile, WindProfile)):
            check_instance("MPCController", name, value, cls)
        self.model = model if model is not None else Model(getattr(cycle, "params", None))
        cyc_params = getattr(cycle, "params", None)
        if isinstance(cyc_params, SystemParams) and cyc_params != self.model.params:
            raise ValueError("MPCController: the reference cycle was made for other params: "
                             + _params_diff(cyc_params, self.model.params))
        self.limits = limits if limits is not None else Limits()
        self.config = c = config if config is not None else MPCConfig()
        if c.horizon_s > cycle.cycle_time_s:
            raise ValueError(f"MPCConfig.horizon_s = {c.horizon_s} s is longer than the "
                             f"reference cycle ({cycle.cycle_time_s:.2f} s)")
        self.wind_profile = wind_profile
        self._mean_profile = wind_profile if wind_profile is not None else WindProfile()
        self.dt = c.dt_guard
        self._solve_every = round(c.dt_fine / c.dt_guard)
        self.table = ReferenceTable(cycle)
        self.cycle = cycle
        #: The QP, its stage maps and its OSQP solver.
        self.qp = TrackingQP(self.model, self.limits, c)
        self.dts = self.qp.dts
        self._edges = self.qp.edges
        #: ``(plan time, its stage edges, their middles, the same two as lists)`` of the
        #: last plan looked at (the lists for ``bisect``, cheaper than NumPy on one value).
        self._plan_grid: tuple[float, np.ndarray, np.ndarray, list[float],
                               list[float]] | None = None
        self.N = self.qp.N
        self._fallback = BaselineController(self.model, self.limits)
        self._terminal = (self.qp.periodic_riccati(self.table, self._mean_profile)
                          if c.terminal_weight > 0 else None)
        self._family = self._build_family(cycle, family)
        #: The winch loop between solves, with the assumed spin drive; the spin floor near
        #: the ground applies (``MPCConfig.spin_floor_*``) unless a reference dives with
        #: negative lift.
        self.guard = WinchGuard(self.model, self.limits, c, self.qp.w_max,
                                floored=(math.isfinite(c.spin_floor_ramp_m) and not any(
                                    reverses_spin(m[2].u[:, 1]) for m in self._family)))
        self._i_main = next(i for i, m in enumerate(self._family) if m[0] == 1.0)
        #: Tallies since ``reset``: QP solves and their actions (``accepted``, ``degraded``,
        #: ``rejected``), solves bridged by the ``shifted`` plan or the ``baseline`` law,
        #: ``reference_switches``, and ``estimate_rejected``: control steps whose estimate
        #: was unusable (no solve: the shifted plan flies, or the command is held).
        self.counts = {"solves": 0, "accepted": 0, "degraded": 0, "rejected": 0,
                       "shifted": 0, "baseline": 0, "reference_switches": 0,
                       "estimate_rejected": 0}
        self.status_counts: dict[str, int] = {}
        self.reset()

    # ----- construction --------------------------------------------------------------------

    def _build_family(self, cycle: Any, family: Sequence[tuple[float, Any]]
                      ) -> list[tuple[float, Any, ReferenceTable, Any]]:
        """``[(scale, cycle, table, terminal)]`` sorted by scale, the main cycle at 1."""
        members = [(1.0, cycle, self.table, self._terminal)]
        prof = self._mean_profile
        for scale, cyc in family:
            _check_cycle(f"the family cycle for wind_scale {scale!r}", cyc)
            scale = float(scale)
            check_range("MPCController", "family wind_scale", scale, 0.0, 10.0, lo_open=True)
            if any(abs(scale - m[0]) < 1e-9 for m in members):
                raise ValueError(f"MPCController: family wind_scale {scale:g} given twice "
                                 "(1 is the main cycle's)")
            cp = getattr(cyc, "params", None)
            if isinstance(cp, SystemParams) and cp != self.model.params:
                raise ValueError(f"MPCController: the family cycle for wind_scale {scale:g} "
                                 f"was made for other params: "
                                 f"{_params_diff(cp, self.model.params)}")
            if self.config.horizon_s > cyc.cycle_time_s:
                raise ValueError(f"MPCConfig.horizon_s = {self.config.horizon_s} s is longer "
                                 f"than the family cycle for wind_scale {scale:g} "
                                 f"({cyc.cycle_time_s:.2f} s)")
            table = ReferenceTable(cyc)
            term = (self.qp.periodic_riccati(table, replace(prof, speed_m_s=prof.speed_m_s * scale))
                    if self.config.terminal_weight > 0 else None)
            members.append((scale, cyc, table, term))
        return sorted(members, key=lambda m: m[0])

    @property
    def reference_scale(self) -> float:
        """Wind scale of the reference being tracked (1 = the main cycle)."""
        return self._family[self._i_ref][0]

    def _observe_scale(self, x: np.ndarray, wind: np.ndarray) -> None:
        """Running mean of the estimated wind speed over the profile's at the ABM."""
        prof = self._mean_profile
        nominal = float(prof.speed(max(float(x[1]), prof.z_floor_m)))
        if not nominal > 0.0:
            return
        k = math.hypot(wind[0], wind[1]) / nominal
        self._scale_mean = running_mean(self._scale_mean, k, self.dt,
                                        self.config.reference_window_s)

    def _pick_reference(self) -> bool:
        """At a cycle wrap: switch to the family member nearest the mean scale."""
        if self._scale_mean is None:  # no family, or nothing observed yet
            return False
        scales = np.array([m[0] for m in self._family])
        j = int(np.argmin(np.abs(scales - self._scale_mean)))
        i = self._i_ref
        if j == i:
            return False
        gap = abs(scales[j] - scales[i])
        if abs(scales[i] - self._scale_mean) - abs(scales[j] - self._scale_mean) < (
                self.config.reference_hysteresis * gap):
            return False
        self._set_reference(j)
        self.counts["reference_switches"] += 1
        return True

    def _set_reference(self, i: int) -> None:
        self._i_ref = i
        _, self.cycle, self.table, self._terminal = self._family[i]

    # ----- run time ------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the plan, the synchronization and the counters, and start OSQP afresh
        (its adapted rho and last iterate would otherwise carry one run into the next)."""
        self.qp.setup_solver()
        self.restart()
        for key in self.counts:
            self.counts[key] = 0
        self.status_counts.clear()

    def restart(self, u_last: np.ndarray | None = None, w_actual: float | None = None) -> None:
        """Forget the plan, the synchronization and the actuator model, keep the counters
        (another law flew meanwhile, e.g. the envelope supervisor's safe reel-in).

        ``u_last`` (N, rad/s), the input last applied, seeds the input-rate limits of the
        first solve (else they start from the reference's input, and the force may jump);
        ``w_actual`` (rad/s) seeds the spin-drive model.
        """
        self._tau: float | None = None
        self._t_last: float | None = None
        self._plan_u: np.ndarray | None = None
        self._plan_x: np.ndarray | None = None
        self._along_plan = False  # linearized along the plan: the spin far from the reference's
        self._plan_ref: np.ndarray | None = None
        self._plan_t = 0.0
        self._z_prev: np.ndarray | None = None
        self._u_prev: np.ndarray | None = None
        self._w_act: float | None = None
        self._w_read_t: float | None = None
        self._w_innov_var: float | None = None
        self._wind_mean: np.ndarray | None = None
        self._wind_var: np.ndarray | None = None
        self._sigma_of: np.ndarray | None = None  # the variance turbulence_m_s is of
        self._sigma = 0.0
        self._scale_mean: float | None = None
        self._set_reference(self._i_main)
        self._k = 0
        self._shifted_in_row = 0
        self._u_hold = np.zeros(2)
        self._last: MpcSolution | None = None
        self._fallback.reset()
        self.guard.reset()
        self.qp.cold_start()  # OSQP's own iterate is the last answer before the pause
        if u_last is not None:
            self._u_prev = np.asarray(u_last, dtype=float).copy()
        if w_actual is not None:
            self._w_act = float(w_actual)

    @property
    def turbulence_m_s(self) -> float:
        """RMS deviation of the estimated wind from its running mean, m/s."""
        v = self._wind_var
        if v is None:
            return 0.0
        if v is not self._sigma_of:  # computed once per variance (a new array each update)
            self._sigma_of, self._sigma = v, math.sqrt(float(v.sum()))
        return self._sigma

    @property
    def econ_weight(self) -> float:
        """Economic weight in force now (``w_econ`` under the turbulence schedule)."""
        c = self.config
        if c.w_econ <= 0.0 or c.econ_sigma_hi == 0.0:
            return c.w_econ
        f = (self.turbulence_m_s - c.econ_sigma_lo) / (c.econ_sigma_hi - c.econ_sigma_lo)
        return c.w_econ * min(max(f, 0.0), 1.0)

    def _observe_wind(self, wind: np.ndarray) -> None:
        """Update the running mean and variance of the estimated wind."""
        if self._wind_mean is None:
            self._wind_mean, self._wind_var = wind.copy(), np.zeros(2)
            return
        a = min(1.0, self.dt / self.config.turbulence_window_s)
        (m0, m1), (v0, v1) = self._wind_mean.tolist(), self._wind_var.tolist()
        d0, d1 = float(wind[0]) - m0, float(wind[1]) - m1  # floats: NumPy's per-call cost
        self._wind_mean = np.array([m0 + a * d0, m1 + a * d1])
        v0, v1 = (1.0 - a) * (v0 + a * d0 * d0), (1.0 - a) * (v1 + a * d1 * d1)
        self._wind_var = np.array([v0, v1])

    @property
    def last_solution(self) -> MpcSolution | None:
        """The most recent ``MpcSolution`` (None before the first solve)."""
        return self._last

    def _wind_along(self, wind: np.ndarray, z_now: float, zs: np.ndarray) -> np.ndarray:
        """The wind at altitudes ``zs`` from the estimate ``wind`` at ``z_now``: (len(zs), 2),
        or ``wind`` itself (2,) where the profile is uniform."""
        if self.wind_profile is None or self.wind_profile.kind == "uniform":
            return wind
        ratio = self.wind_profile.speed(zs) / self.wind_profile.speed(z_now)
        return wind[None, :] * np.asarray(ratio)[:, None]

    def solve(self, t: float, x0: np.ndarray, wind: np.ndarray) -> MpcSolution:
        """Solve the QP at time ``t`` (s) from state ``x0`` with estimated wind ``wind``."""
        tic = time.perf_counter()
        c, N = self.config, self.N
        self.counts["solves"] += 1
        hint = None if self._tau is None else self._tau + (t - self._t_last)
        tau = self.table.sync(x0, hint, c.sync_behind_s, c.sync_ahead_s)
        if (self._tau is not None and tau < self._tau - 0.5 * self.table.T
                and self._pick_reference()):  # the cycle wrapped: its reference may change
            # the new cycle's start need not be where the old one's was: search it whole
            tau = self.table.sync(x0, None)
        taus = tau + self._edges
        xr, ur = self.table.at(taus)
        u_prev = self._u_prev.copy() if self._u_prev is not None else ur[0].copy()
        if self._w_act is not None:  # the plan's spin starts from the drive's actual spin
            u_prev[1] = self._w_act
        # linearization point (the spin gap: u_prev's spin against the reference's; none
        # before the first input, where u_prev is the reference's)
        gap = abs(float(u_prev[1]) - float(ur[0, 1]))
        if self._along_plan:
            self._along_plan = gap > c.linearize_spin_gap_exit
        elif gap > c.linearize_spin_gap and self.guard.F_avail is None:
            self._along_plan = True
        along = c.linearize_along
        if along == "auto":  # the plan in turbulence, the reference in steady wind
            along = "prediction" if self.turbulence_m_s > c.econ_sigma_lo else "reference"
        if self._plan_x is not None and (
                (along == "prediction" and self._shifted_in_row == 0)
                or (self._along_plan and t - self._plan_t < self._edges[-1])):
            xl, ul = self._shifted_plan(t)
        else:
            xl, ul = xr.copy(), ur.copy()
        # the first stage is linearized at the estimate and the input last applied: the
        # fast aerodynamic mode (~0.3 s period) makes the first-stage prediction sensitive
        # to the input's linearization point
        xl[0] = x0
        ul[0] = u_prev
        ul[N] = ul[N - 1]  # the last point, there for its constraints, holds the last input
        w_min = c.spin_linearization_min
        if w_min > 0.0:  # no zero spin: the smooth sign's Jacobian has no lift there
            w_l = ul[:, 1]
            near = np.abs(w_l) < w_min
            if near.any():
                ul[near, 1] = np.where(w_l[near] < 0.0, -w_min, w_min)
        ws = self._wind_along(np.asarray(wind, float), float(x0[1]), xl[:, 1])
        if self._terminal is not None:
            taus_t, Ps = self._terminal
            j = round((float(taus[-1]) % self.table.T) / (taus_t[1] - taus_t[0])) % len(taus_t)
            PN = Ps[j] * c.terminal_weight
        else:
            PN = np.zeros((4, 4))
        got = self.qp.solve(x0, xl, ul, ws, xr, ur, u_prev,
                            self.guard.spin_floor(x0) if self.guard.floored else None,
                            self.turbulence_m_s, self.econ_weight, PN, self._z_prev)
        if got is None:
            return self._reject(t, tau, "qp data invalid", tic)
        info, x_opt = got
        action = OSQP_STATUS_ACTION.get(int(info.status_val), REJECTED)
        if action == DEGRADED and not (math.isfinite(info.prim_res)
                                       and info.prim_res <= c.degraded_residual_max):
            action = REJECTED  # an unconverged iterate far from feasible is no answer
        z = np.asarray(x_opt, dtype=float) if x_opt is not None else np.full(self.qp.n, np.nan)
        U = z[4 * N:6 * N].reshape(N, 2) * _SU
        ok = bool(np.isfinite(z).all() and (U >= self.qp.u_ok_lo).all()
                  and (U <= self.qp.u_ok_hi).all())
        if action != REJECTED and not ok:
            action = REJECTED
        status = info.status
        self.status_counts[status] = self.status_counts.get(status, 0) + 1
        self.counts[action] += 1
        self._tau, self._t_last = tau, t
        if ok:
            predicted = np.empty((N + 1, 4))
            predicted[0] = x0
            np.multiply(z[:4 * N].reshape(N, 4), _SX, out=predicted[1:])
        else:
            predicted = np.full((N + 1, 4), np.nan)
        if action != REJECTED:
            self._z_prev = self.qp.shift(z)
            predicted.flags.writeable = False  # handed to viewers through Command
            xr.flags.writeable = False
            self._plan_u, self._plan_x, self._plan_t = U.copy(), predicted, t
            self._plan_ref = xr
            self._shifted_in_row = 0
        sol = MpcSolution(U[0].copy() if ok else np.full(2, np.nan), status, action,
                          int(info.iter), time.perf_counter() - tic,
                          float(z[6 * N:].max()) if ok else math.nan, predicted, tau,
                          U if ok else np.zeros((0, 2)))
        self._last = sol
        return sol

    def _reject(self, t: float, tau: float, status: str, tic: float) -> MpcSolution:
        """Record a solve that produced no usable answer."""
        self.status_counts[status] = self.status_counts.get(status, 0) + 1
        self.counts[REJECTED] += 1
        self._tau, self._t_last = tau, t
        sol = MpcSolution(np.full(2, np.nan), status, REJECTED, 0, time.perf_counter() - tic,
                          math.nan, np.full((self.N + 1, 4), np.nan), tau)
        self._last = sol
        return sol

    def _plan_edges(self) -> tuple[np.ndarray, np.ndarray, list[float], list[float]]:
        """Stage edges of the accepted plan (s) and their middles (s), as arrays and as
        lists (for ``bisect``); computed once per plan (the guard loop reads them several
        times between solves)."""
        grid = self._plan_grid
        if grid is None or grid[0] != self._plan_t:
            edges = self._plan_t + self._edges
            mids = 0.5 * (edges[:-1] + edges[1:])
            grid = (self._plan_t, edges, mids, edges.tolist(), mids.tolist())
            self._plan_grid = grid
        return grid[1:]

    def _plan_stage(self, t: float) -> int:
        """Index of the accepted plan's stage holding time ``t`` (s): -1 before it, N
        after it (``np.searchsorted(edges, t + 1e-9, side="right") - 1``)."""
        return bisect.bisect_right(self._plan_edges()[2], t + 1e-9) - 1

    def _plan_at(self, t: float) -> np.ndarray | None:
        """The accepted plan's input at time ``t`` (s), or None once it has run out."""
        if self._plan_u is None:
            return None
        k = self._plan_stage(t)
        if k >= self.N:
            return None
        return self._plan_u[max(k, 0)]

    def _shifted_plan(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Previous plan resampled on the new stage grid (linearization along prediction)."""
        N = self.N
        edges_old = self._plan_edges()[0]
        edges_new = t + self._edges
        xs = np.column_stack([np.interp(edges_new, edges_old, self._plan_x[:, i])
                              for i in range(4)])
        mids = edges_new[:N]
        k = np.clip(np.searchsorted(edges_old, mids + 1e-9, side="right") - 1, 0, N - 1)
        us = self._plan_u[k]
        return xs, np.vstack([us, us[-1:]])

    def _plan_spin_at(self, t: float) -> float | None:
        """The accepted plan's spin at time ``t`` (s), rad/s: linear between stage middles
        (each stage holds its average), or None once the plan has run out."""
        if self._plan_u is None:
            return None
        _, _, edges, mids = self._plan_edges()
        if t >= edges[-1]:
            return None
        return _interp(t, mids, self._plan_u[:, 1])

    def _planned_rope_speed(self, t: float) -> tuple[float, float] | None:
        """Rope speed (m/s) and its rate (m/s^2) of the accepted plan at time ``t`` (s)."""
        if self._plan_x is None:
            return None
        k = self._plan_stage(t)
        if not 0 <= k < self.N:
            return None
        edges = self._plan_edges()[2]
        xa, xb = self._plan_x[k].tolist(), self._plan_x[k + 1].tolist()
        va = (xa[0] * xa[2] + xa[1] * xa[3]) / math.hypot(xa[0], xa[1])
        vb = (xb[0] * xb[2] + xb[1] * xb[3]) / math.hypot(xb[0], xb[1])
        h = edges[k + 1] - edges[k]
        f = (t - edges[k]) / h
        return va + f * (vb - va), (vb - va) / h

    def _inner_loop(self, t: float, x: np.ndarray, u: np.ndarray, wind: np.ndarray,
                    track: bool, v_d: float | None = None,
                    v_abm: float | None = None) -> tuple[float, float, bool]:
        """The guard's step at time ``t`` (s) on the plan's input ``u``, following the
        plan's rope speed when ``track`` (``WinchGuard.step``): ``(F_rw, w_cyl, acted)``."""
        return self.guard.step(x, u, wind, self.turbulence_m_s, self._w_act,
                               self._planned_rope_speed(t) if track else None, v_d, v_abm)

    def _read_spin(self, estimate: Estimate) -> None:
        """Blend the tachometer's reading, if any, into the assumed actual spin.

        The weight is ``spin_reading_gain``, scaled down by ``(spin_innovation_std /
        s)^2`` when the running RMS ``s`` of the new samples' innovations (reading minus
        assumed spin; a sample is new when its time ``extra["w_cyl_t"]`` changes) exceeds
        ``spin_innovation_std``.
        """
        c = self.config
        w_meas = estimate.reading("w_cyl")
        if w_meas is None:
            return
        t_m = estimate.reading("w_cyl_t")
        if self._w_act is None:
            self._w_act, self._w_read_t = w_meas, t_m
            return
        g = c.spin_reading_gain
        if c.spin_innovation_std > 0.0:
            s2 = c.spin_innovation_std**2
            if t_m is None or t_m != self._w_read_t:
                self._w_read_t = t_m
                v = s2 if self._w_innov_var is None else self._w_innov_var
                self._w_innov_var = v + 0.1 * ((w_meas - self._w_act) ** 2 - v)
            if self._w_innov_var is not None and self._w_innov_var > s2:
                g *= s2 / self._w_innov_var
        self._w_act = w_meas if g >= 1.0 else self._w_act + g * (w_meas - self._w_act)

    def step(self, t: float, estimate: Estimate) -> Command:
        """Inputs for the next ``dt_guard`` seconds (N, rad/s).

        Modes: ``mpc`` (an accepted plan), ``shifted`` (the last accepted plan, after a
        rejected solve or an unusable estimate), ``baseline`` (the heuristic law, once
        the shifted plan is exhausted or too old), ``hold`` (an unusable estimate and no
        plan: the previous command is held). An estimate is unusable when it is not
        finite or puts the ABM at the winch (rope length 0 m).

        ``Command.info`` holds floats (flags are 1.0 / 0.0). On a step that solves the QP
        (one step in ``dt_fine / dt_guard``, and any step without a plan; not on an
        unusable estimate):

        - ``solve_ms``: wall time of the whole solve (linearization, QP update, OSQP), ms;
        - ``qp_iterations``: OSQP's iterations, a count (0 when the QP data were refused
          before OSQP ran);
        - ``slack_max``: the largest scaled constraint slack, dimensionless (0 when every
          tightened constraint holds; NaN without a finite answer);
        - ``tau_s``: the reference's synchronized cycle time, s;
        - ``qp_accepted``: 1.0 when the solve was accepted or degraded, 0.0 when rejected;
        - ``econ_weight``: the economic weight in force (``econ_weight``), per 100 kW;
        - ``reference_scale``: the wind scale of the reference tracked (1 = main cycle);
        - ``along_plan``: 1.0 while the spin-gap switch linearizes along the last plan
          (``MPCConfig.linearize_spin_gap``).

        On the other steps these keys are absent (NaN in the closed loop's
        ``Run.control``). On some steps, present only then (1.0):

        - ``fallback_shifted``, ``fallback_baseline``, ``fallback_hold``: the mode was
          ``shifted``, ``baseline`` or ``hold``;
        - ``estimate_rejected``: the estimate was unusable (counted in
          ``counts["estimate_rejected"]``).

        On every step:

        - ``guard_active``: 1.0 when the inter-sample guard changed the plan's winch force
          (rope-speed band, rope-force cap, rope-length stop; not the drum damper);
        - ``rope_stop``: the rope-length stop (``MPCConfig.stop_check_s``): 0 off,
          1 speed ceiling, 2 brake;
        - ``F_plan``: the plan's winch force before the guard (in ``hold`` the held
          command's), N;
        - ``w_cyl_assumed``: the actual spin the controller assumes at the step's start
          (the drive model's, with the tachometer's reading blended in), rad/s (only with
          a modelled spin drive, ``MPCConfig.spin_drive_tau_s > 0``);
        - ``F_winch_available``: what the winch is watched to deliver, N (only while the
          capability watch, ``MPCConfig.winch_shortfall_N``, has seen a shortfall, and
          the estimate is usable).
        """
        x = np.asarray(estimate.x, dtype=float)
        wind = np.asarray(estimate.wind, dtype=float)
        info: dict[str, float] = {}
        if self.guard.has_drive:
            self._read_spin(estimate)
        # usable: finite, and not at the winch (rope length 0: no rope direction)
        usable = (all(map(math.isfinite, x.ravel().tolist()))
                  and all(map(math.isfinite, wind.ravel().tolist()))
                  and (x[0] != 0.0 or x[1] != 0.0))
        sol = None
        if usable:
            self._observe_wind(wind)
            if len(self._family) > 1:
                self._observe_scale(x, wind)
        if usable and (self._k % self._solve_every == 0 or self._plan_u is None):
            sol = self.solve(t, x, wind)
            info.update({"solve_ms": sol.solve_time_s * 1e3, "qp_iterations": sol.iterations,
                         "slack_max": sol.slack_max, "tau_s": sol.tau,
                         "qp_accepted": float(sol.action != REJECTED),
                         "econ_weight": self.econ_weight,
                         "reference_scale": self.reference_scale,
                         "along_plan": float(self._along_plan)})
            if sol.action == REJECTED:
                self._shifted_in_row += 1
        elif not usable:
            info["estimate_rejected"] = 1.0
            self.counts["estimate_rejected"] += 1
        self._k += 1
        u_plan = self._plan_at(t)
        stale = self._shifted_in_row > self.config.max_shifted_solves
        if u_plan is not None and not stale and (self._shifted_in_row == 0 and usable):
            mode, u = "mpc", np.array(u_plan, dtype=float)
            if self.guard.has_drive:  # the actual spin follows the plan's ramp
                w_next = self._plan_spin_at(t + self.dt)
                u[1] = u[1] if w_next is None else w_next
        elif u_plan is not None and not stale:
            mode, u = "shifted", np.array(u_plan, dtype=float)
            info["fallback_shifted"] = 1.0
            if sol is not None:
                self.counts["shifted"] += 1
        elif usable:
            mode, u = "baseline", self._fallback.step(t, Estimate(t, x, wind)).u
            info["fallback_baseline"] = 1.0
            if sol is not None:
                self.counts["baseline"] += 1
        else:
            mode = "hold"
            u = self._u_prev if self._u_prev is not None else self.table.at(0.0)[1]
            info["fallback_hold"] = 1.0
        if usable:
            v_d = estimate.reading("v_d")
            self.guard.watch_winch(estimate.reading("F_winch"),
                                   None if self._u_prev is None else self._u_prev[0])
            if self.guard.F_avail is not None:
                info["F_winch_available"] = self.guard.F_avail
            F, w, acted = self._inner_loop(
                t, x, u, wind, track=(mode == "mpc" and self.config.speed_tracking), v_d=v_d,
                v_abm=self.guard.damper_reference(estimate, v_d))
        else:
            F, w, acted = float(u[0]), float(u[1]), False
            self.guard.stop_mode = 0.0
        info["guard_active"] = float(acted)
        info["rope_stop"] = self.guard.stop_mode
        info["F_plan"] = float(u[0])
        if self.guard.has_drive:
            if self._w_act is None:  # the drive starts settled at the first command
                self._w_act = w
            info["w_cyl_assumed"] = self._w_act
            self._w_act = self.guard.drive.response(self._w_act, w, self.dt)[0]
        self._u_prev = np.array([F, w])
        if mode in ("mpc", "shifted"):  # the plan the inputs come from, for the viewer
            return Command(F, w, mode, info, predicted=self._plan_x, reference=self._plan_ref)
        return Command(F, w, mode, info)
