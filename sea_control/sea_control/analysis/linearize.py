"""LTI models of the core's loop, read off the objects the core builds.

Nothing here designs a filter or a control law: the blocks come from the
coefficients of the core's ``DiscreteFilter`` objects (DOB, feedforward, PID
derivative), the PID gains, the MPC's augmented model, Kalman gain and QP cost
(probed through ``linear_cost`` / ``unconstrained_first_move``), and the plant's
``two_mass_model.continuous_model``. With gravity off and no limit active, the
response from the reference to the force is exactly what the simulator
(``sea_sim.analysis.perturbed.run``, ``sea_sim.sim.inprocess.simulate``) computes,
sample for sample (the disturbance paths hold D_l, D_s per sample where the
simulator holds them per substep). Plain numpy/scipy: the controller's stability
gate (``sea_control.analysis.stability``) builds its loops here.

Signals (all per control sample k):

    r       reference deflection theta_d_ref [rad] (= tau_ref / K)
    y       measured deflection theta_d [rad]
    u_c     law output [N m]
    dhat    DOB estimate [N m] (DOB modes)
    c       command u_c - dhat (or u_c) [N m]
    tau_a   torque the plant applies and reports over [k, k+1) [N m]: c, or c one
            sample late (``extra_delay``)
    tau_phys  torque that physically acts on the motor (= tau_a when closed)
    d_s, d_l  spring and link disturbances [N m], held over the sample

Margins: the loop is cut between tau_a and tau_phys, i.e. where an actuator
gain or phase error would sit. The DOB's own torque input (the plant's report,
tau[k-1]) stays on the controller side of the cut: the driver reports what it
was asked for, not what physically acts. Cutting before that tap instead
would leave the DOB's integral action (1 / (1 - Q1 z^-1)) out of L and make
the DOB loops look as if they had no low-frequency gain.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from sea_control.dob import DisturbanceObserver
from sea_control.force_controller import ForceController, check_mode
from sea_control.lti_convert import cont2discrete_zoh
from sea_control.mpc import ModelPredictiveController
from sea_control.nominal_model import NominalPlant
from sea_control.params import DobParams, PlantParams, StackConfig
from sea_control.two_mass_model import continuous_model
from sea_control.analysis.lti import (Block, PeriodicSystem, System, Transfer, delay, feedback,
                                      from_filter, from_tf, interconnect, static)

__all__ = ["ClosedLoop", "LawBlocks", "plant_block", "link_plant_block", "mpc_law_gains",
           "dob_law_blocks", "law_blocks", "close_loop", "build_loop", "closed_system"]


def _reduced_model(p: PlantParams):
    """(A, B) of ``continuous_model`` on the states [theta_d, w_m, w_l] (the
    rigid-body mode projected out; see ``plant_block``); inputs as its."""
    a, b = continuous_model(p)
    t = np.array([[1.0 / p.gear_ratio, 0.0, -1.0, 0.0],
                  [0.0, 1.0, 0.0, 0.0],
                  [0.0, 0.0, 0.0, 1.0]])
    rigid = np.array([p.gear_ratio, 0.0, 1.0, 0.0])
    if np.abs(a @ rigid).max() > 1e-9 * np.abs(a).max():
        raise ValueError("plant model changed: the rigid-body mode is no longer decoupled")
    return t @ a @ np.linalg.pinv(t), t @ b


def _frozen(*mats):
    for m in mats:
        m.flags.writeable = False   # shared through the cache
    return mats


# a tuner's check runs the same few hundred perturbed plants at every point (at 32 an
# LRU over them would miss every time); an entry is a few 3x3 matrices
PLANT_CACHE = 1024


@functools.lru_cache(maxsize=PLANT_CACHE)
def plant_block(p: PlantParams, dt: float) -> Block:
    """The simulated plant from (tau_phys, d_s, d_l) [N m] to the deflection y [rad].

    Parameters
    ----------
    p : PlantParams
        The plant (possibly perturbed) as ``SeaPlant`` would simulate it.
    dt : float
        Control period [s]; zero-order-hold discretisation.

    Notes
    -----
    ``continuous_model`` has 4 states [theta_m, w_m, theta_l, w_l]; the rigid-body
    mode (motor and link turning together) is invisible in theta_d and sits at
    z = 1, which would pollute the pole check. Projecting onto
    [theta_d, w_m, w_l] removes exactly that mode: its direction [N, 0, 1, 0]
    is mapped to zero by A, so the projection is exact. For the held motor
    torque the ZOH is exact (as the plant's substeps are); the disturbances are
    held per substep in the simulation, per sample here. Cached per (plant, dt):
    the discretisation is the costly part of building a loop, and a plant's
    blocks are never changed.
    """
    a_r, b_r = _reduced_model(p)
    c_r, d_r = np.array([[1.0, 0.0, 0.0]]), np.zeros((1, 3))
    ad, bd, cd, dd = cont2discrete_zoh(a_r, b_r, c_r, d_r, dt)
    return Block(*_frozen(ad, bd, cd, dd), ("tau_phys", "d_s", "d_l"), ("y",))


@functools.lru_cache(maxsize=PLANT_CACHE)
def link_plant_block(p: PlantParams, dt: float, with_angle: bool = True) -> Block:
    """The plant as ``plant_block``, with the link's side as outputs too: for a loop
    that feeds the link's state back (an impedance) and for the interaction port.

    Outputs (per sample k, ZOH-exact for inputs held over the sample):

    y        deflection theta_d [rad]
    theta_l  link angle [rad] (``with_angle`` only)
    omega_l  link velocity at the sample [rad/s]
    v_l      the link's mean velocity over [k, k+1): (theta_l[k+1] - theta_l[k]) / dt
             [rad/s]; for a link torque d_l held over the sample, d_l v_l dt is
             exactly the work it does on the link in that sample

    States [theta_d, w_m, w_l, theta_l]: the reduced model of ``plant_block`` and
    the link angle integrating w_l. Nothing in the plant depends on theta_l (no
    gravity in the linear model), so without ``with_angle`` that state is left
    out exactly; with it, and nothing feeding theta_l back, it is a pole at z = 1
    (the link's position is free).
    """
    a_r, b_r = _reduced_model(p)
    a = np.zeros((4, 4))
    a[:3, :3] = a_r
    a[3, 2] = 1.0                       # d theta_l / dt = w_l
    b = np.vstack([b_r, np.zeros((1, 3))])
    ad, bd, *_ = cont2discrete_zoh(a, b, np.eye(4), np.zeros((4, 3)), dt)
    # theta_l[k+1] - theta_l[k] = (ad[3] - e_3) x + bd[3] u: independent of theta_l
    step_row = ad[3].copy()
    step_row[3] -= 1.0
    rows = [np.eye(4)[0], np.eye(4)[3], np.eye(4)[2], step_row / dt]
    feed = [np.zeros(3), np.zeros(3), np.zeros(3), bd[3] / dt]
    names = ["y", "theta_l", "omega_l", "v_l"]
    n = 4
    if not with_angle:
        rows, feed, names = rows[:1] + rows[2:], feed[:1] + feed[2:], names[:1] + names[2:]
        ad, bd, n = ad[:3, :3], bd[:3], 3
    c = np.array([r[:n] for r in rows])
    d = np.array(feed)
    return Block(*_frozen(np.ascontiguousarray(ad), np.ascontiguousarray(bd), c, d),
                 ("tau_phys", "d_s", "d_l"), tuple(names))


@dataclass(frozen=True)
class MpcGains:
    """The MPC's unconstrained law, u = u_prev - h (Qz z + Qu u_prev + Qr r_vec)."""
    kz: np.ndarray        # h Qz, (nz,)
    ku: float             # h Qu
    kr: np.ndarray        # h Qr, (P,): weight of each previewed reference sample
    a: np.ndarray         # augmented model [x; d]
    b: np.ndarray
    c: np.ndarray
    kalman: np.ndarray    # (nz,)
    output_scale: float   # 1 (rad) or K (N m)
    offsets: np.ndarray   # control periods ahead of each previewed reference sample
    periods: int = 1      # control periods per MPC sample (it solves in phase 0)


def mpc_law_gains(mpc: ModelPredictiveController) -> MpcGains:
    """Read the linear law off the core's MPC through its public methods.

    ``linear_cost`` is linear in (z, u_prev, reference); probing it with unit
    vectors gives the matrices, and ``unconstrained_first_move`` gives the first
    row h of H^-1 (du = -h q). The controller is restored afterwards.
    """
    nz, horizon = mpc.A.shape[0], mpc.horizon
    saved = mpc.u_prev
    try:
        mpc.u_prev = 0.0
        zero_z, zero_r = np.zeros(nz), np.zeros(horizon)
        q_z = np.column_stack([mpc.linear_cost(e, zero_r) for e in np.eye(nz)])
        q_r = np.column_stack([mpc.linear_cost(zero_z, e) for e in np.eye(horizon)])
        mpc.u_prev = 1.0
        q_u = mpc.linear_cost(zero_z, zero_r)
    finally:
        mpc.u_prev = saved
    h = np.array([-mpc.unconstrained_first_move(e) for e in np.eye(mpc.moves)])
    # the estimator predicts every control period (A_period), whatever the MPC's rate
    return MpcGains(kz=h @ q_z, ku=float(h @ q_u), kr=h @ q_r, a=mpc.A_period,
                    b=mpc.B_period.ravel(), c=mpc.C.ravel(), kalman=mpc.kalman_gain.ravel(),
                    output_scale=mpc.output_scale, offsets=mpc.preview_offsets(),
                    periods=mpc.periods_per_sample)


def _mpc_block(g: MpcGains) -> Block:
    """The MPC law with its Kalman filter as a block (y, r_mpc) -> u_c.

    States [z_pred; u_prev]. Per step (as ``ModelPredictiveController.step``):
    z_f = z_p + L (s y - C z_p); u = u_prev - kz z_f - ku u_prev - r_mpc;
    z_p+ = A z_f + B u; u_prev+ = u. ``r_mpc`` is the reference term h Qr r_vec
    (a gain times r without preview, see ``ClosedLoop``).
    """
    nz = g.a.shape[0]
    m = np.eye(nz) - np.outer(g.kalman, g.c)
    ly = g.kalman * g.output_scale
    cu_x = np.concatenate([-g.kz @ m, [1.0 - g.ku]])      # u from the state
    du_y, du_r = -float(g.kz @ ly), -1.0                  # u from y and r_mpc
    a = np.zeros((nz + 1, nz + 1))
    a[:nz, :nz] = g.a @ m
    a[:nz] += np.outer(g.b, cu_x)
    a[nz] = cu_x
    b = np.zeros((nz + 1, 2))
    b[:nz, 0] = g.a @ ly + g.b * du_y
    b[:nz, 1] = g.b * du_r
    b[nz] = [du_y, du_r]
    return Block(a, b, cu_x[None, :], np.array([[du_y, du_r]]), ("y", "r_mpc"), ("u_c",))


def _mpc_hold_block(g: MpcGains) -> Block:
    """The MPC between its solves (phases 1..n-1 of its sample): the estimator only
    predicts, z_p+ = A z_p + B u_prev, and the move is held, u = u_prev; y and
    r_mpc are not read. Same states as ``_mpc_block``."""
    nz = g.a.shape[0]
    a = np.zeros((nz + 1, nz + 1))
    a[:nz, :nz] = g.a
    a[:nz, nz] = g.b
    a[nz, nz] = 1.0
    c = np.zeros((1, nz + 1))
    c[0, nz] = 1.0
    return Block(a, np.zeros((nz + 1, 2)), c, np.zeros((1, 2)), ("y", "r_mpc"), ("u_c",))


def _pid_blocks(ctrl: ForceController, with_ff: bool) -> list[Block]:
    """u_c = FF(z) r + PID(z) (r - y), from the core's PID and feedforward objects.

    PID(z) = kp + D(z) + (ki dt / 2)(z + 1)/(z - 1): the Tustin integral of
    ``PidController.step``; D(z) is its derivative filter.
    """
    law = ctrl.law("ff_pid" if with_ff else "pid")
    pid = law.pid
    half = 0.5 * pid.ki * pid.dt
    blocks = [static([[1.0, -1.0]], ("r", "y"), ("e",)),
              static([[pid.kp]], ("e",), ("u_p",)),
              from_filter(pid.derivative_filter, "e", "u_d"),
              from_tf([half, half], [1.0, -1.0], "e", "u_i")]
    terms = ["u_p", "u_d", "u_i"]
    if with_ff:
        blocks.append(from_filter(law.ff.filter, "r", "u_ff"))
        terms.append("u_ff")
    blocks.append(static([[1.0] * len(terms)], terms, ("u_c",)))
    return blocks


def _dob_blocks(dob: DisturbanceObserver) -> list[Block]:
    """The DOB and the command, from the core's two filters F and T.

    previous_torque: dhat[k] = F(z) y[k] - Q1(z) tau_a[k-1], c = u_c - dhat.
    The forms that read ahead: the observer's estimate is F y[k] less the part
    of (T tau_a)[k] fixed by tau_a[<= k-1], i.e. R(z) tau_a[k-1] with
    R = z (T - t0), t0 = T's feedthrough; the controller closes the rest,
    c = (u_c - estimate) / (1 - t0) (as ``ForceController.step``).
    """
    blocks = [from_filter(dob.inverse_model_filter, "y", "dhat_y"),
              delay("tau_a", "tau_prev", 1)]
    if not dob.reads_ahead:
        return blocks + [from_filter(dob.q1_filter, "tau_prev", "dhat_tau"),
                         static([[1.0, -1.0]], ("dhat_y", "dhat_tau"), ("dhat",)),
                         static([[1.0, -1.0]], ("u_c", "dhat"), ("c",))]
    t = dob.q1_filter
    b, a = np.asarray(t.b), np.asarray(t.a)
    rest = np.append(b[1:] - b[0] * a[1:], 0.0)
    q0 = dob.torque_feedthrough
    return blocks + [from_tf(rest, a, "tau_prev", "dhat_tau"),
                     static([[1.0, -1.0]], ("dhat_y", "dhat_tau"), ("dhat",)),
                     static([[1.0 / (1.0 - q0), -1.0 / (1.0 - q0)]], ("u_c", "dhat"), ("c",))]


@functools.lru_cache(maxsize=32)
def dob_law_blocks(plant: PlantParams, dob: DobParams, dt: float) -> tuple[Block, ...]:
    """``_dob_blocks`` of the DOB the controller builds from ``plant`` (its nominal
    model), ``dob`` and ``dt``. Cached: designing the DOB's filters is most of the
    cost of a DOB mode's law blocks, and a change of the laws' gains leaves it as it is."""
    blocks = tuple(_dob_blocks(DisturbanceObserver.from_params(NominalPlant.from_params(plant),
                                                               dob, dt)))
    for blk in blocks:
        _frozen(blk.a, blk.b, blk.c, blk.d)
    return blocks


@dataclass(frozen=True)
class ClosedLoop:
    """One mode's loop around one plant, closed and opened at the plant input.

    closed : inputs (r or r_mpc, d_s, d_l), outputs (y, tau_a)
    opened : inputs (tau_phys, r or r_mpc, d_s, d_l), outputs (y, tau_a): the loop
        cut between the torque the plant reports (tau_a, which the DOB reads) and
        the torque that physically acts (tau_phys); L = -tau_a / tau_phys.
    mpc : the MPC gains (MPC modes), for the reference term.
    preview : the MPC previews the reference: the reference input is then
        ``r_mpc`` and ``tracking`` applies the (non-causal) preview gain.
    """
    mode: str
    closed: System | PeriodicSystem
    opened: System | PeriodicSystem
    spring_stiffness: float        # nominal K [N m/rad]: force = K y
    mpc: MpcGains | None
    preview: bool

    @property
    def dt(self) -> float:
        return self.closed.dt

    @property
    def periods(self) -> int:
        """Control periods per MPC sample: 1 for a time-invariant loop; n > 1 for an
        MPC that solves every n periods (a periodic loop: its responses are the 0th
        harmonic, ``PeriodicSystem.freqresp``; its margins ``frequency.margins``
        finds from the frame's stability, its |S| from the lifted loop)."""
        return self.closed.periods

    def _reference_gain(self, f_hz) -> np.ndarray | float:
        """r -> r_mpc with preview: s sum_j kr_j r[k+o_j], r[k+o_j] = z^o_j r[k], o_j
        the preview offsets (j n at n periods per MPC sample; without preview the
        held reference is the static gain s sum_j kr_j inside the loop)."""
        g = self.mpc
        z = np.exp(2j * np.pi * np.atleast_1d(f_hz)[:, None] * self.dt)
        powers = z ** g.offsets[None, :]
        return g.output_scale * (powers @ g.kr)

    def tracking(self, f_hz) -> np.ndarray:
        """T(z) = force / force reference (= y / r)."""
        if not self.preview:
            return self.closed.freqresp(f_hz, "y", "r")
        return self.closed.freqresp(f_hz, "y", "r_mpc") * self._reference_gain(f_hz)

    def loop_gain(self, f_hz) -> np.ndarray:
        """L(z) at the plant input (negative-feedback convention: S = 1 / (1 + L))."""
        return -self.opened.freqresp(f_hz, "tau_a", "tau_phys")

    def loop_transfer(self) -> Transfer:
        """L(z) as ``loop_gain``, prepared for many evaluations (``lti.Transfer``);
        a time-invariant loop only."""
        s = self.opened
        i, o = s.inputs.index("tau_phys"), s.outputs.index("tau_a")
        return Transfer(s.a, s.b[:, i], -s.c[o], -float(s.d[o, i]), s.dt)

    def sensitivity(self, f_hz) -> np.ndarray:
        return 1.0 / (1.0 + self.loop_gain(f_hz))

    def sensitivity_gain(self, f_hz) -> np.ndarray:
        """|S| at each frequency f; for a periodic loop the largest singular value
        of the lifted S = (I + L)^-1 over a frame: the largest gain of an input
        at f or at its aliases f + m / (n T_s) (for a loop that is in fact
        time-invariant, the largest |S| among them). At n = 1, |S|; its peak over
        the frequencies is the loop's H-infinity norm either way."""
        if self.periods == 1:
            return np.abs(self.sensitivity(f_hz))
        loop = -self.opened.lifted_freqresp(f_hz, "tau_a", "tau_phys")
        eye = np.eye(self.periods)[None]
        return np.linalg.svd(np.linalg.inv(eye + loop), compute_uv=False)[:, 0]

    def disturbance_to_force(self, f_hz, which: str = "d_l") -> np.ndarray:
        """Spring torque per N m of link (``d_l``) or spring (``d_s``) disturbance."""
        return self.spring_stiffness * self.closed.freqresp(f_hz, "y", which)

    def is_stable(self) -> bool:
        return self.closed.is_stable()


@dataclass(frozen=True)
class LawBlocks:
    """A mode's controller side of the loop (law, DOB, command sum), plant-independent.

    ``phases``: the blocks of each control period of the law's cycle, one tuple
    per period (one for a time-invariant law; n for an MPC solving every n
    periods: its solve, then n - 1 periods holding the move)."""
    phases: tuple[tuple[Block, ...], ...]
    mpc: MpcGains | None
    preview: bool


def law_blocks(cfg: StackConfig, mode: str,
               controller: ForceController | None = None) -> LawBlocks:
    """The blocks of ``mode`` from a fresh ``ForceController(cfg, mode)``: build
    once, reuse for several plants or delays (the MPC set-up is the costly part).

    ``controller``: one already built from ``cfg`` (in any mode: every law exists
    in each), read instead of building another; its state is left as it was."""
    spec = check_mode(mode)
    dt = cfg.sample_time_s
    if controller is not None and controller.cfg != cfg:
        raise ValueError("law_blocks: the controller was built from another configuration")
    ctrl = controller if controller is not None else ForceController(cfg, mode)
    law: list[Block]
    mpc = None
    preview = spec.law == "mpc" and cfg.mpc.reference_preview
    hold: list[Block] = []
    if spec.law == "mpc":
        mpc = mpc_law_gains(ctrl.mpc)
        law = [_mpc_block(mpc)]
        hold = [_mpc_hold_block(mpc)]
        if not preview:
            law.append(static([[mpc.output_scale * float(mpc.kr.sum())]], ("r",), ("r_mpc",)))
            hold.append(law[-1])
    else:
        law = _pid_blocks(ctrl, with_ff=spec.law == "ff_pid")
    if spec.use_dob:
        rest = list(dob_law_blocks(cfg.plant, cfg.dob, dt))
    else:
        rest = [static([[1.0]], ("u_c",), ("c",))]
    solve = tuple(law + rest)
    periods = mpc.periods if mpc is not None else 1
    return LawBlocks((solve,) + (tuple(hold + rest),) * (periods - 1), mpc, preview)


def build_loop(cfg: StackConfig, mode: str, plant: PlantParams | None = None,
               extra_delay: int = 0, actuator_gain: float = 1.0,
               law: LawBlocks | None = None) -> ClosedLoop:
    """The linear loop of ``mode`` around a plant.

    Parameters
    ----------
    cfg : StackConfig
        Controllers (they keep the nominal model ``cfg.plant``).
    mode : str
    plant : PlantParams, optional
        The plant the loop runs on (default: the nominal one).
    extra_delay : int
        Samples between command and applied torque (as the simulator's
        ``perturbed.run``).
    actuator_gain : float
        tau_phys = gain * tau_a in the closed loop (1: exact actuator); used to
        check gain margins against the closed-loop poles.
    law : LawBlocks, optional
        ``law_blocks(cfg, mode)`` already built.
    """
    law = law or law_blocks(cfg, mode)
    opened = _opened(cfg, plant, extra_delay, law)
    closed = feedback(opened, "tau_a", "tau_phys", actuator_gain)   # tau_phys = gain tau_a
    return ClosedLoop(mode, closed, opened, cfg.plant.spring_stiffness, law.mpc, law.preview)


def _opened(cfg: StackConfig, plant: PlantParams | None, extra_delay: int,
            law: LawBlocks) -> System | PeriodicSystem:
    """The loop opened at the actuator (tau_phys in, tau_a out)."""
    ref_in = "r_mpc" if law.preview else "r"
    return close_loop(law, _around(cfg, plant, extra_delay), ("tau_phys", ref_in, "d_s", "d_l"),
                      ("y", "tau_a"), cfg.sample_time_s)


def _around(cfg: StackConfig, plant: PlantParams | None, extra_delay: int) -> list[Block]:
    return [plant_block(plant or cfg.plant, cfg.sample_time_s),
            delay("c", "tau_a", extra_delay)]


def closed_system(cfg: StackConfig, mode: str, plant: PlantParams | None = None,
                  extra_delay: int = 0, actuator_gain: float = 1.0,
                  law: LawBlocks | None = None) -> System | PeriodicSystem:
    """``build_loop(...).closed`` alone (the same arguments and the same numbers): what
    a stability verdict reads, without the rest of ``ClosedLoop``."""
    law = law or law_blocks(cfg, mode)
    return feedback(_opened(cfg, plant, extra_delay, law), "tau_a", "tau_phys", actuator_gain)


def close_loop(law: LawBlocks, around: list[Block], inputs, outputs,
               dt: float) -> System | PeriodicSystem:
    """``law``'s blocks, each phase's, wired with the blocks ``around`` them (the
    plant, the command's delay, an outer loop): one ``System``, or a
    ``PeriodicSystem`` of one per phase."""
    systems = [interconnect(list(blocks) + list(around), inputs, outputs, dt)
               for blocks in law.phases]
    return systems[0] if len(systems) == 1 else PeriodicSystem(tuple(systems))
