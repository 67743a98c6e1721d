"""The paper's blocks in the catalogue: a small instance of each, with the parameter values of their docstrings."""

from __future__ import annotations

from collections.abc import Callable

from ..base import Block
from . import (
    IDA_PBC_GAINS,
    IDAPBC,
    SIMULATION_PARAMS,
    AdaptiveFlux,
    AlgebraicFlux,
    BacksteppingIntegral,
    DigitalSensorless,
    FluxErrorGain,
    FluxObserver,
    FluxPosition,
    IntegralStateFeedback,
    KalmanObserver,
    KKLMomentumObserver,
    LevitatedBall,
    LuenbergerMomentumObserver,
    VirtualOutput,
)

__all__ = ["EXAMPLES"]

#: A small instance of every block class in ``blocks.maglev.__all__``.
EXAMPLES: dict[str, Callable[[], Block]] = {
    "LevitatedBall": lambda: LevitatedBall(SIMULATION_PARAMS),
    "VirtualOutput": lambda: VirtualOutput(eps=1 / 300, l=-5e-4),
    "AlgebraicFlux": lambda: AlgebraicFlux(l=-5e-4),
    "FluxObserver": lambda: FluxObserver(SIMULATION_PARAMS, 8000.0),
    "KKLMomentumObserver": lambda: KKLMomentumObserver(SIMULATION_PARAMS, gamma_p=30.0),
    "LuenbergerMomentumObserver": lambda: LuenbergerMomentumObserver(SIMULATION_PARAMS, c1=700.0, c2=1e4),
    "IDAPBC": lambda: IDAPBC(SIMULATION_PARAMS, **IDA_PBC_GAINS),
    "BacksteppingIntegral": lambda: BacksteppingIntegral(SIMULATION_PARAMS, Ki=1.0, gamma1=340.0, gamma2=3.0),
    "IntegralStateFeedback": lambda: IntegralStateFeedback(SIMULATION_PARAMS, 220.0, 3401.0, 1119.0, 45349.0),
    # the flux-based sensorless scheme (docs/sensorless.md)
    "FluxPosition": lambda: FluxPosition(eps=0.01, db=5e-5, l=-5e-4),
    "FluxErrorGain": lambda: FluxErrorGain(eps=0.01, l=-5e-4),
    "AdaptiveFlux": lambda: AdaptiveFlux(SIMULATION_PARAMS, lam0=0.1, R0=2.0),
    "KalmanObserver": lambda: KalmanObserver(SIMULATION_PARAMS, "ekf", sample_period=1e-3),
    # the sensorless scheme as one discrete block (docs/digital.md)
    "DigitalSensorless": lambda: DigitalSensorless(
        SIMULATION_PARAMS,
        1e-3,
        10,
        5.0,
        0.01,
        316.0,
        20.0,
        1.0,
        0.5,
        15625.0,
        39.0,
        30.0,
        0.0,
        1000.0,
        -5e-4,
        5e-5,
        0.02,
        (220.0, 3401.0, 1119.0, 45349.0),
        SIMULATION_PARAMS.flux_eq,
        2.0,
        -SIMULATION_PARAMS.c,
        0.0,
        0.2,
    ),
}
