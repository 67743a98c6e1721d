"""The flux-based sensorless scheme (docs/sensorless.md) as one discrete block: what a microcontroller runs.

Every ``Ts`` seconds :class:`DigitalSensorless` reads one current sample ``i[k]`` and the reference,
advances the observer and the controller, and stores the voltage it will apply from the *next* hit
on: one sample of computation delay. Its outputs are held between hits (a zero-order hold on the
plant). The discretization, stated once (docs/digital.md):

* the flux ``lam_hat`` and the resistance ``R_hat`` by forward Euler, with the voltage term exact:
  the voltage over ``[t_k, t_k+1)`` is the held ``u_C[k] + s[k]`` the block itself issued;
* the probing ``s[k] = A0 sin(2 pi t_k / eps)`` held over each sample; its ripple in the flux at the
  hits is exactly ``eps S_d[k]`` with ``S_d`` the sampled primitive (:func:`sampled_primitive`), the
  ``S`` the position, the ripple-free flux and the regressor use;
* Lemma 1 on ``x2f``: a ring buffer of ``2N + 1`` samples (``N = d / Ts``), the delay ``H_d`` its
  middle sample, the moving average ``Z_2d`` the trapezoid rule over it (exactly centred at ``t - d``
  and zero on a probing period of whole samples);
* the gradient estimator and the controller's integral by forward Euler;
* the stable linear filters (the KKL's ``z`` and ``p_f``) by their exact zero-order-hold maps.
"""

from __future__ import annotations

import math

from numba.extending import register_jitable

from ..base import Block, Param, Relation, param_index
from ..validate import finite, in_range, negative, nonnegative, positive, positive_int
from .observers import project_below
from .plant import BallParams, check_params

__all__ = ["DigitalSensorless", "sampled_primitive", "DIGITAL_STATES"]

#: The named discrete states of :class:`DigitalSensorless`, in order; the ring buffer ``x2f[0..2N]`` follows.
DIGITAL_STATES = ("lam_hat", "R_hat", "e", "z", "p_f", "xi", "u_C", "sum", "x2f", "lam_a", "lt")
_LAM, _R, _E, _Z, _PF, _XI, _UC, _SUM, _X2F, _LAMA, _LT = range(len(DIGITAL_STATES))
_NS = len(DIGITAL_STATES)

_DIGITAL = param_index(
    "DigitalSensorless",
    "Ts",
    "N",
    "m",
    "g",
    "c",
    "k",
    "A0",
    "eps",
    "gamma",
    "L0",
    "L1",
    "tau",
    "rho0",
    "rho1",
    "gamma_p",
    "force",
    "a_pf",
    "l",
    "db",
    "t_start",
    "k1",
    "k2",
    "k3",
    "ki",
    "lam_star",
    "measured",
)


@register_jitable
def sampled_primitive(t: float, A0: float, eps: float, Ts: float) -> float:
    """``S_d(t_k)``: ``eps S_d`` is the ripple that the held probing ``A0 sin(2 pi t_j / eps)`` leaves at ``t_k``.

    ``Ts sum_{j<k} sin(j theta) = const - Ts cos((k - 1/2) theta) / (2 sin(theta / 2))`` with
    ``theta = 2 pi Ts / eps``, so ``S_d = -(A0 Ts / (2 eps sin(theta / 2))) cos(2 pi t_k / eps - theta / 2)``;
    it tends to ``S = -(A0 / 2 pi) cos(2 pi t / eps)`` as ``Ts / eps -> 0``. Numba-callable.

    Examples
    --------
    >>> round(sampled_primitive(0.0, 5.0, 0.01, 1e-7) / (-5.0 / (2 * math.pi)), 9)
    1.0
    """
    theta = 2.0 * math.pi * Ts / eps
    return -(A0 * Ts / (2.0 * eps * math.sin(0.5 * theta))) * math.cos(2.0 * math.pi * t / eps - 0.5 * theta)


def _whole_delay(Ts: float, N: float, eps: float) -> bool:
    """``N Ts`` is a whole number of probing periods (``d = n eps``), to rounding."""
    r = N * Ts / eps
    return abs(r - round(r)) < 1e-9 * max(1.0, r) and round(r) >= 1


class DigitalSensorless(Block):
    """The sensorless observer and its integral state feedback, sampled every ``Ts`` (module docstring).

    Inputs ``i`` (the current sample, as the ADC gives it), ``q_ref`` and ``v`` (the coil voltage,
    used with ``measured`` only). Outputs, held between
    hits: ``u_C`` (the controller's voltage, computed at the previous hit), ``s`` (the probing),
    and for the record ``q_hat``, ``lam_a``, ``R_hat``, ``p_f``, ``lt``, as of the previous hit.
    At hit ``k``, from ``y = -k i[k]``: ``x2f = min(y / lam_hat + eps S_d db / lam_a, l)`` with
    ``lam_a = lam_hat - eps S_d``; the regressand ``E = lam_a (x2f[k - N] - Z_2d[x2f])``; the
    gradient ``e += Ts gamma S_d (E - S_d e)`` from ``t_start``; ``lt = (lam_hat / x2f) e / eps``;
    ``lam_hat += Ts (R_hat y / k + u_C[k] + s[k] - L(t) lt)`` (``v[k]`` in place of ``u_C[k] + s[k]`` if ``measured``), ``R_hat -= Ts rho(t) (y / k) lt``
    (``L``, ``rho`` scheduled from ``L0``, ``rho0`` to ``L1``, ``rho1`` with ``tau``); the KKL
    ``p_hat = z + gamma_p x2f``; ``p_f``; and the command
    ``u_C[k+1] = R_hat i - k1 (lam_a - lam_star) - k2 (q_hat - q_ref) - k3 p_f - ki xi``.

    Parameters
    ----------
    params : BallParams
        The model: ``m``, ``g``, ``c``, ``k`` (never ``R``).
    sample_period : float
        ``Ts`` [s], > 0; ``N Ts`` must be whole probing periods.
    N : int
        Samples per delay ``d`` (the ring buffer holds ``2N + 1``), >= 1.
    A0, eps : float
        Probing amplitude [V] (>= 0; 0 switches it off, for the bridge) and period [s].
    gamma : float
        Gradient gain [1/(V^2 s)], >= 0.
    L0, L1, tau, rho0, rho1 : float
        The flux gain's and the resistance gain's schedules, > 0.
    gamma_p, force : float
        KKL gain (> 0) and the probing's mean extra force [N].
    a_pf : float
        Pole of the momentum filter [1/s], > 0.
    l : float
        Projection bound of ``x2f`` [m], < 0.
    db : float
        Ripple correction (``ripple_correction``).
    t_start : float
        When the gradient starts [s], >= 0.
    gains : tuple of float
        ``(k1, k2, k3, ki)``.
    lam0, R0, x2f0, p0, u0 : float
        Initial flux, resistance, position ``q0 - c`` (the buffer's rest value), momentum and voltage.
    measured : bool
        Integrate the voltage sample at input ``v`` (a voltage ADC on the coil) instead of the
        block's own command ``u_C[k] + s[k]`` (``v`` is then read but unused).

    Examples
    --------
    >>> from blocks.maglev.plant import SIMULATION_PARAMS as P
    >>> b = DigitalSensorless(P, 1e-3, 10, 5.0, 0.01, 316.0, 20.0, 1.0, 0.5, 15625.0, 39.0, 30.0, 0.0,
    ...                       1000.0, -5e-4, 5e-5, 0.02, (220.0, 3401.0, 1119.0, 45349.0),
    ...                       P.flux_eq, 2.0, -P.c, 0.0, 0.2)
    >>> b.x0.size, b.sample_period, [p.name for p in b.outputs][:2]
    (32, 0.001, ['u_C', 's'])
    """

    param_index = _DIGITAL
    nonsmooth = "x2f is projected onto x2f <= l (a kink there); the ring buffer's slot follows t"

    def __init__(
        self,
        params: BallParams,
        sample_period: float,
        N: int,
        A0: float,
        eps: float,
        gamma: float,
        L0: float,
        L1: float,
        tau: float,
        rho0: float,
        rho1: float,
        gamma_p: float,
        force: float,
        a_pf: float,
        l: float,
        db: float,
        t_start: float,
        gains: tuple[float, float, float, float],
        lam0: float,
        R0: float,
        x2f0: float,
        p0: float,
        u0: float,
        measured: bool = False,
    ) -> None:
        who = "DigitalSensorless"
        P = check_params(who, params)
        Ts = positive(who, "sample_period", sample_period)
        N = positive_int(who, "N", N)
        if len(gains) != 4:
            raise ValueError(f"{who}: gains must be (k1, k2, k3, ki), got {gains!r}")
        x2f0 = project_below(finite(who, "x2f0", x2f0), negative(who, "l", l))
        lam0 = positive(who, "lam0", lam0)
        lam_a0 = lam0  # S_d's mean is 0; the start's own ripple is left to the transient
        z0 = finite(who, "p0", p0) - gamma_p * x2f0
        x0 = [lam0, finite(who, "R0", R0), 0.0, z0, p0, 0.0, finite(who, "u0", u0), (2 * N + 1) * x2f0]
        x0 += [x2f0, lam_a0, 0.0] + [x2f0] * (2 * N + 1)
        k1, k2, k3, ki = (finite(who, name, g) for name, g in zip(("k1", "k2", "k3", "ki"), gains))
        super().__init__(
            inputs={"i": 1, "q_ref": 1, "v": 1},
            outputs={"u_C": 1, "s": 1, "q_hat": 1, "lam_a": 1, "R_hat": 1, "p_f": 1, "lt": 1},
            units={"i": "A", "q_ref": "m", "v": "V", "u_C": "V", "s": "V", "q_hat": "m", "lam_a": "Wb", "R_hat": "Ohm"},
            params={
                "Ts": Param(Ts, positive, unit="s"),
                "N": Param(float(N), positive),
                **P.declared("m", "g", "c", "k"),
                "A0": Param(A0, nonnegative, unit="V"),
                "eps": Param(eps, positive, unit="s"),
                "gamma": Param(gamma, nonnegative),
                "L0": Param(L0, positive, unit="1/s"),
                "L1": Param(L1, positive, unit="1/s"),
                "tau": Param(tau, positive, unit="s"),
                "rho0": Param(rho0, positive),
                "rho1": Param(rho1, positive),
                "gamma_p": Param(gamma_p, positive, unit="kg/s"),
                "force": Param(force, finite, unit="N"),
                "a_pf": Param(a_pf, positive, unit="1/s"),
                "l": Param(l, negative, unit="m"),
                "db": Param(db, finite),
                "t_start": Param(t_start, nonnegative, unit="s"),
                "k1": Param(k1, finite),
                "k2": Param(k2, finite),
                "k3": Param(k3, finite),
                "ki": Param(ki, nonnegative),
                "lam_star": Param(math.sqrt(2.0 * P.k * P.m * P.g), positive, unit="Wb"),
                "measured": Param(1.0 if measured else 0.0, in_range(0.0, 1.0)),
            },
            relations=[
                Relation(("Ts", "N", "eps"), _whole_delay, "N Ts a whole number (>= 1) of probing periods eps"),
            ],
            state="discrete",
            x0=x0,
            sample_period=Ts,
            feedthrough=False,
            state_names=list(DIGITAL_STATES) + [f"buf{j}" for j in range(2 * N + 1)],
        )
        self._N = N

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = x[_UC]
        y[1] = p[_DIGITAL.A0] * math.sin(2.0 * math.pi * t / p[_DIGITAL.eps])
        y[2] = p[_DIGITAL.c] + x[_X2F]
        y[3] = x[_LAMA]
        y[4] = x[_R]
        y[5] = x[_PF]
        y[6] = x[_LT]

    @staticmethod
    def update(t, x, u, p, xn):
        Ts, eps, A0, k, m = p[_DIGITAL.Ts], p[_DIGITAL.eps], p[_DIGITAL.A0], p[_DIGITAL.k], p[_DIGITAL.m]
        l, gp = p[_DIGITAL.l], p[_DIGITAL.gamma_p]
        N = int(p[_DIGITAL.N])
        M = 2 * N + 1
        for j in range(x.size):
            xn[j] = x[j]
        # the position from flux and current, the ripple-free flux
        S = sampled_primitive(t, A0, eps, Ts) if A0 > 0.0 else 0.0
        y = -k * u[0]
        lam_hat, R_hat = x[_LAM], x[_R]
        lam_a = lam_hat - eps * S
        x2f = project_below(y / lam_hat + eps * S * p[_DIGITAL.db] / lam_a, l)
        # Lemma 1 on the ring buffer: slot k mod M takes x2f[k], dropping x2f[k - M]
        kk = int(math.floor(t / Ts + 0.5))
        w = kk % M
        total = x[_SUM] - x[_NS + w] + x2f
        xn[_NS + w] = x2f
        xn[_SUM] = total
        oldest = x[_NS + (w + 1) % M]
        mean = (total - 0.5 * (x2f + oldest)) / (2.0 * N)
        E = lam_a * (x[_NS + (kk - N) % M] - mean)
        e = x[_E]
        if t >= p[_DIGITAL.t_start] - 1e-9 * Ts:
            xn[_E] = e + Ts * p[_DIGITAL.gamma] * S * (E - S * e)
        lt = (lam_hat / x2f) * e / eps
        # the flux and resistance, gains scheduled; the voltage over this sample is exact
        decay = math.exp(-t / p[_DIGITAL.tau])
        L = p[_DIGITAL.L1] + (p[_DIGITAL.L0] - p[_DIGITAL.L1]) * decay
        rho = p[_DIGITAL.rho1] + (p[_DIGITAL.rho0] - p[_DIGITAL.rho1]) * decay
        s = A0 * math.sin(2.0 * math.pi * t / eps)
        yk = y / k
        v = u[2] if p[_DIGITAL.measured] > 0.5 else x[_UC] + s
        xn[_LAM] = lam_hat + Ts * (R_hat * yk + v - L * lt)
        xn[_R] = R_hat - Ts * rho * yk * lt
        # the KKL momentum observer and the filter, exact zero-order-hold maps
        a = math.exp(-gp * Ts / m)
        f = lam_a * lam_a / (2.0 * k) + p[_DIGITAL.force] - (gp * gp / m) * x2f - m * p[_DIGITAL.g]
        xn[_Z] = a * x[_Z] + (1.0 - a) * (m / gp) * f
        p_hat = x[_Z] + gp * x2f
        b = math.exp(-p[_DIGITAL.a_pf] * Ts)
        xn[_PF] = b * x[_PF] + (1.0 - b) * p_hat
        # the controller: applied from the next hit on
        err = x2f + p[_DIGITAL.c] - u[1]
        xn[_UC] = (
            R_hat * u[0]
            - p[_DIGITAL.k1] * (lam_a - p[_DIGITAL.lam_star])
            - p[_DIGITAL.k2] * err
            - p[_DIGITAL.k3] * x[_PF]
            - p[_DIGITAL.ki] * x[_XI]
        )
        xn[_XI] = x[_XI] + Ts * err
        xn[_X2F] = x2f
        xn[_LAMA] = lam_a
        xn[_LT] = lt
