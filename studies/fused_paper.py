"""The paper's state-feedback loop with the observer, fused by hand into one numba loop.

The reference the compiled engine is held to in the ``bench`` study: the
diagram ``systems.maglev.loops.paper_loop("state-feedback", noise=...)`` (plant,
probing, current sensor, the composed :class:`systems.maglev.observer.AdaptiveObserver`,
IDA-PBC, pulse reference) written out equation by equation, with the engine's
step semantics (``systems.interpreted``, ``docs/architecture.md``):

* classical RK4, the stage state ``x_k + (dt a_s,s-1) k_{s-1}`` and the new
  state ``x_k + (dt b_0) k_0 + ... + (dt b_3) k_3`` summed in stage order;
* the delay ``H_d`` and the weighted zero-order hold ``Z_2d`` of ``y = -k i``
  through stage-exact ring buffers: at stage ``s`` of step ``k`` the delayed
  value is the input at stage ``s`` of step ``k - N`` (0 before);
  ``Z_2d`` as ``m' = y - y(t - 2d)``, output ``m / 2d``;
* the sensor's noise ``noise (2 uniform01(seed, k) - 1)`` drawn from the
  step counter ``k`` (an unheld discrete output with one sample per step), the
  true current passing through at every stage;
* the pulse reference, a held discrete output sampled at ``t_k`` only;
* the probing ``s(t)``, ``S(t - d)`` in closed form at each stage time;
* the virtual-output gradient switched on at ``t_start`` (with the block's
  rounding margin) and the projection ``min(., l)``.

Every expression keeps the operand order of the block kernels, so the result
equals the engine's bit for bit (tests/studies/test_fused_paper.py).
States are local scalars; the only arrays are the two delay lines and the
recorded samples.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from blocks.maglev.observers import project_below
from blocks.rng import uniform01

__all__ = ["fused_params", "fused_paper", "run_fused"]

# layout of the parameter vector of `fused_paper`
_NAMES = (
    "m", "g", "R", "c", "k", "A0", "eps", "d", "w", "l", "a", "gamma", "t_start", "gamma_R", "gamma_lambda",
    "gamma_p", "Kp", "alpha", "noise", "seed", "low", "high", "period", "duty", "delay",
    "lam0", "qmc0", "p0", "th0", "v10", "v20", "ph0", "R0", "lh0", "z0", "k_inv", "gR_start",
)  # fmt: skip
_IDX = {n: j for j, n in enumerate(_NAMES)}
_PULSE_TOL = 1e-9  # blocks.sources._TOL


def fused_params(loop) -> np.ndarray:
    """The parameter vector of :func:`fused_paper` read from a ``paper_loop("state-feedback", ...)``.

    Raises ``ValueError`` for a loop the fused equations do not cover
    (sensorless mode, a Luenberger momentum observer, quantization, a noise
    sample period, another reference or estimator).
    """
    from blocks import Pulse
    from systems.maglev.observer import AdaptiveObserver

    if getattr(loop, "mode", None) != "state-feedback":
        raise ValueError("fused_params: only the state-feedback paper_loop is fused")
    T, P = loop.tuning, loop.params
    obs, sensor, ref, ball, ctrl = (loop.blocks[n] for n in ("obs", "sensor", "ref", "ball", "ctrl"))
    if not isinstance(obs, AdaptiveObserver) or T.momentum != "kkl":
        raise ValueError("fused_params: the fused loop has the built-in observer with the KKL momentum observer")
    if sensor.param("quantum") != 0.0 or sensor.sample_period is not None:
        raise ValueError("fused_params: the fused sensor has no quantization and one noise sample per step")
    if not isinstance(ref, Pulse):
        raise ValueError("fused_params: the fused reference is a Pulse")
    ob = obs.blocks
    x_obs = {n: float(ob[n].x0[0]) for n in ("wzoh", "theta2", "v1", "v2", "phiR", "R", "flux", "momentum")}
    v = {
        **{n: ball.param(n) for n in ("m", "g", "R", "c", "k")},
        "A0": ob["probe"].param("A0"),
        "eps": ob["probe"].param("eps"),
        "d": ob["probe"].param("delay"),
        "w": ob["wzoh"].param("w"),
        "l": ob["yv"].param("l"),
        "a": ob["v1"].param("a"),
        "gamma": ob["theta2"].param("gamma"),
        "t_start": ob["theta2"].param("start"),
        "gamma_R": ob["R"].param("gamma"),
        "gR_start": ob["R"].param("start"),
        "gamma_lambda": ob["flux"].param("gamma_lambda"),
        "gamma_p": ob["momentum"].param("gamma_p"),
        "Kp": ctrl.param("Kp"),
        "alpha": ctrl.param("alpha"),
        "noise": sensor.param("noise"),
        "seed": sensor.param("seed"),
        **{n: ref.param(n) for n in ("low", "high", "period", "duty", "delay")},
        "lam0": float(ball.x0[0]),
        "qmc0": float(ball.x0[1]),
        "p0": float(ball.x0[2]),
        "th0": x_obs["theta2"],
        "v10": x_obs["v1"],
        "v20": x_obs["v2"],
        "ph0": x_obs["phiR"],
        "R0": x_obs["R"],
        "lh0": x_obs["flux"],
        "z0": x_obs["momentum"],
        "k_inv": ob["y_k"].param("k"),
    }
    if x_obs["wzoh"] != 0.0 or ob["y"].param("k") != -P.k or ob["probe"].param("delay") != T.d:
        raise ValueError("fused_params: unexpected observer construction")
    if ob["delay"].param("d") != T.d or ob["probe"].param("A0") != loop.blocks["probe"].param("A0"):
        raise ValueError("fused_params: unexpected observer construction")
    return np.array([float(np.asarray(v[n]).ravel()[0]) for n in _NAMES])


@njit(cache=False, nogil=True)
def fused_paper(n_steps, dt, prm, n_delay, n_wzoh, record_every, out_q, out_qhat):
    """Integrate the loop ``n_steps`` steps of RK4; record ``q``, ``q_hat`` every ``record_every`` steps.

    Returns ``(steps_done, n_recorded)``; ``steps_done < n_steps`` when the
    ball reached the magnet (the plant's guard) at step ``steps_done``.
    """
    m, g, R, c, kk = prm[0], prm[1], prm[2], prm[3], prm[4]
    A0, eps, d, w, l, a = prm[5], prm[6], prm[7], prm[8], prm[9], prm[10]
    gamma, t_start, gR, gl, gp = prm[11], prm[12], prm[13], prm[14], prm[15]
    Kp, alpha, noise, seed = prm[16], prm[17], prm[18], prm[19]
    low, high, period, duty, pdelay = prm[20], prm[21], prm[22], prm[23], prm[24]
    k_inv, gR_start = prm[35], prm[36]
    neg_k = -kk
    lam_star = math.sqrt(2.0 * kk * m * g)
    R_k = R / kk
    two_k = 2.0 * kk
    mg = m * g
    gain_p = alpha / m + Kp
    gp_m = gp / m
    gp2_m = gp * gp / m
    two_pi = 2.0 * math.pi
    S_amp = -(A0 / (2.0 * math.pi))
    th_off = t_start - 1e-9 * (1.0 + t_start)
    R_off = gR_start - 1e-9 * (1.0 + gR_start)
    # RK4: subdiagonal of a, b, c (systems.methods)
    a1 = dt * 0.5
    a3 = dt * 1.0
    b0 = dt * (1.0 / 6.0)
    b1 = dt * (2.0 / 6.0)
    bs = (b0, b1, b1, b0)
    cs = (0.0, 0.5, 0.5, 1.0)
    dbuf = np.zeros((n_delay, 4))
    wbuf = np.zeros((n_wzoh, 4))

    # continuous states: plant (lam, q - c, p), observer (Z_2d, theta2, v1, v2, phiR, R_hat, lam_hat, z)
    X0, X1, X2 = prm[25], prm[26], prm[27]
    Xw, Xth, Xv1, Xv2, Xph, XR, Xlh, Xz = 0.0, prm[28], prm[29], prm[30], prm[31], prm[32], prm[33], prm[34]
    # previous stage's derivatives
    K0 = K1 = K2 = Kw = Kth = Kv1 = Kv2 = Kph = KR = Klh = Kz = 0.0
    q_ref = low
    n_rec = 0
    for k in range(n_steps + 1):
        t = k * dt
        last = k == n_steps
        r1 = k % n_delay
        r2 = k % n_wzoh
        nz = noise * (2.0 * uniform01(seed, float(k)) - 1.0)
        A0_, A1_, A2_ = X0, X1, X2
        Aw, Ath, Av1, Av2, Aph, AR, Alh, Az = Xw, Xth, Xv1, Xv2, Xph, XR, Xlh, Xz
        for s in range(1 if last else 4):
            ts = t + cs[s] * dt
            if s == 0:
                x0, x1, x2 = X0, X1, X2
                xw, xth, xv1, xv2, xph, xR, xlh, xz = Xw, Xth, Xv1, Xv2, Xph, XR, Xlh, Xz
                # the held reference, sampled at t_k
                tau = (t - pdelay) / period
                if tau < -_PULSE_TOL:
                    q_ref = low
                else:
                    phase = tau - math.floor(tau + _PULSE_TOL)
                    q_ref = high if phase < duty - _PULSE_TOL else low
            else:
                f = a3 if s == 3 else a1
                x0, x1, x2 = X0 + f * K0, X1 + f * K1, X2 + f * K2
                xw, xth = Xw + f * Kw, Xth + f * Kth
                xv1, xv2, xph = Xv1 + f * Kv1, Xv2 + f * Kv2, Xph + f * Kph
                xR, xlh, xz = XR + f * KR, Xlh + f * Klh, Xz + f * Kz
            # outputs
            q = x1 + c
            i = -x0 * x1 / kk
            i_meas = i + nz
            probe = A0 * math.sin(two_pi * (ts - 0.0) / eps)
            uC = R * i - Kp * ((x0 - lam_star) / alpha + (q - q_ref)) - gain_p * x2
            u = 0.0 + uC + probe
            y = neg_k * i_meas
            yd = dbuf[r1, s] if k >= n_delay else 0.0
            yw = wbuf[r2, s] if k >= n_wzoh else 0.0
            Y = 0.0 + yd - xw / w
            S = S_amp * math.cos(two_pi * (ts - d) / eps)
            yv = project_below(xth / eps, l)
            lam_alg = y / project_below(yv, l)
            YR = -xv1 + a * (lam_alg - xv2)
            if s == 0:
                if x1 >= 0.0:
                    return k, n_rec
                if k % record_every == 0:
                    out_q[n_rec] = q
                    out_qhat[n_rec] = c + yv
                    n_rec += 1
                if last:
                    break
            dbuf[r1, s] = y
            wbuf[r2, s] = y
            # derivatives
            K0 = R_k * x0 * x1 + u
            K1 = x2 / m
            K2 = x0 * x0 / two_k - mg
            Kw = y - yw
            Kth = 0.0 if ts < th_off else gamma * S * (Y - S * xth)
            Kv1 = a * (u - xv1)
            Kv2 = a * (lam_alg - xv2)
            Kph = a * (k_inv * y - xph)
            KR = 0.0 if ts < R_off else gR * xph * (YR - xph * xR)
            Klh = (xR / kk) * y + u - gl * (y - yv * xlh)
            Kz = -gp_m * xz + xlh * xlh / two_k - gp2_m * yv - mg
            f = bs[s]
            A0_ += f * K0
            A1_ += f * K1
            A2_ += f * K2
            Aw += f * Kw
            Ath += f * Kth
            Av1 += f * Kv1
            Av2 += f * Kv2
            Aph += f * Kph
            AR += f * KR
            Alh += f * Klh
            Az += f * Kz
        if not last:
            X0, X1, X2 = A0_, A1_, A2_
            Xw, Xth, Xv1, Xv2, Xph, XR, Xlh, Xz = Aw, Ath, Av1, Av2, Aph, AR, Alh, Az
    return n_steps, n_rec


def run_fused(loop, t_final: float, dt: float, record_every: int = 1):
    """``(t, q, q_hat)`` of the fused loop over ``round(t_final / dt)`` steps, as the engine records them."""
    from systems.methods import whole_steps
    from systems.simulate import n_steps_for

    n = n_steps_for(t_final, dt)
    prm = fused_params(loop)
    nd = whole_steps(prm[_IDX["d"]], dt, "fused: delay d")
    nw = whole_steps(prm[_IDX["w"]], dt, "fused: WZOH width")
    out_q, out_qhat = np.zeros(n // record_every + 1), np.zeros(n // record_every + 1)
    done, n_rec = fused_paper(n, dt, prm, nd, nw, record_every, out_q, out_qhat)
    if done < n:
        raise RuntimeError(f"fused: the ball reached the magnet at step {done}")
    return np.arange(n_rec) * record_every * dt, out_q[:n_rec], out_qhat[:n_rec]
