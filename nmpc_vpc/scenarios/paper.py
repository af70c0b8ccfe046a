"""The paper's scenarios, and a car on a sinusoid in place of its CarSim experiment.

The paper's experiments and what we changed of them: docs/formulation.md §9.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import ModelError
from ..models import differential_drive, kinematic_bicycle
from ..references import circle, figure8, sinusoid
from .base import Scenario

#: Physical limits of the paper presets (§9.1): |Dv| <= 0.05 m/s, |Domega| <= 0.2 rad/s
#: per step; |v| <= 0.5 m/s and |omega| <= 1 rad/s are the model's input limits.
PAPER_INCREMENTS = (0.05, 0.2)


#: Our tuning of the paper presets (same horizon, bounds and solver): the error weight
#: is anisotropic in the path frame (x_e along, y_e across, theta_e), 10 / 100 / 1, and
#: the Riccati terminal cost of that weight is scaled by 3. Found by a grid search over
#: Q in {3, 10, 30} x {10, 30, 100} x {1, 3} and scale in {1, 3, 10} on the figure 8
#: (docs/nmpc.md); it reaches the 1 cm tube in under 6 s with every formulation.
TUNED = {"Q": [10.0, 100.0, 1.0], "terminal_cost": "riccati", "terminal_scale": 3.0}
TUNINGS = ("paper", "tuned")


def _paper_controller(tuning: str) -> dict[str, Any]:
    # §9.1: N = 3, Nu = 2, eta1 = 3 I, eta2 = I, T = 0.1 s.
    if tuning not in TUNINGS:
        raise ModelError(f"tuning {tuning!r} is unknown; use one of {', '.join(TUNINGS)}.")
    base = {"horizon": 3, "control_horizon": 2, "Q": 3.0, "R": 1.0, "dt": 0.1,
            "increment_bounds": PAPER_INCREMENTS}
    return {**base, **(TUNED if tuning == "tuned" else {})}


def paper_circle(start: str = "ahead", duration: float = 10 * np.pi, tuning: str = "paper"
                 ) -> Scenario:
    """The paper's circle (Section 5.1): ``v_r = 0.2 m/s``, ``omega_r = 0.2 rad/s``.

    Parameters
    ----------
    start : {"ahead", "behind"}
        The paper's sentence contradicts itself (§9.2). ``"ahead"`` follows its symbols:
        reference from ``X_r(0) = (1, 0, 0)``, robot at ``X(0) = (1.2, 0, 0)``, 0.2 m ahead
        on the track. ``"behind"`` follows its words: the reference starts at 1.2, the
        robot at 1.0.
    duration : float
        Seconds (default one lap, 10 pi).
    tuning : {"paper", "tuned"}
        The paper's weights (``Q = 3 I``, ``R = I``, no terminal cost) or ours
        (:data:`TUNED`).
    """
    if start == "ahead":
        ref, x0 = circle(1.0, 0.2, start=(1.0, 0.0)), np.array([1.2, 0.0, 0.0])
    elif start == "behind":
        ref, x0 = circle(1.0, 0.2, start=(1.2, 0.0)), np.array([1.0, 0.0, 0.0])
    else:
        raise ModelError(f"start {start!r} is unknown; use 'ahead' or 'behind'.")
    name = "paper-circle" + ("" if start == "ahead" else "-behind") + \
        ("" if tuning == "paper" else "-tuned")
    return Scenario(
        name, differential_drive(), ref, x0, duration, controller=_paper_controller(tuning),
        transient=5.0,
        figures={"path": 4, "heading": 5, "v": 6, "omega": 7, "position_error": 8,
                 "heading_error": 9} if tuning == "paper" else {},
        description="Hu et al. (2019) Sec. 5.1: circle of radius 1 m at 0.2 m/s",
        tuning=tuning, setup={"formulation": "paper"},
    )


def paper_figure8(duration: float = 40 * np.pi, tuning: str = "paper") -> Scenario:
    """The paper's figure 8 (Section 5.2): ``x_r = sin(0.1 t)``, ``y_r = 2 sin(0.05 t)``.

    Reference from ``(0, 0, 0.7854)``, robot from ``(0.3, 0, 0.7)`` (§9.3); one period
    is 40 pi s. With the paper's weights at N = 3 the lateral error stays at 0.16-0.2 m
    for the whole period; ``tuning="tuned"`` (:data:`TUNED`) reaches 1 cm within 6 s.
    """
    return Scenario(
        "paper-figure8" + ("" if tuning == "paper" else "-tuned"), differential_drive(),
        figure8(), np.array([0.3, 0.0, 0.7]), duration,
        controller=_paper_controller(tuning), transient=20.0,
        figures={"path": 10, "heading": 11, "v": 12, "omega": 13, "position_error": 14,
                 "heading_error": 15, "comparison_path": 16,
                 "comparison_position_error": 17, "comparison_heading_error": 18}
        if tuning == "paper" else {},
        description="Hu et al. (2019) Sec. 5.2: figure 8, x = sin(0.1 t), y = 2 sin(0.05 t)",
        tuning=tuning, setup={"formulation": "paper"},
    )


def sinusoid_bicycle(duration: float = 16.0) -> Scenario:
    """A kinematic bicycle (car, L = 2.7 m) on a sinusoid at 5 m/s, starting 1 m off.

    Stands in for the paper's CarSim experiment (Fig. 19), which needs proprietary
    software (§9.4).
    """
    model = kinematic_bicycle(wheelbase=2.7, v_min=0.0, v_max=10.0, steer_max=0.5)
    ref = sinusoid(amplitude=2.0, wavelength=40.0, speed=5.0)
    return Scenario(
        "sinusoid-bicycle", model, ref, np.array([0.0, 1.0, 0.0]), duration,
        controller={"formulation": "rti", "horizon": 10, "control_horizon": 4,
                    "Q": [1.0, 1.0, 0.5], "R": [0.1, 1.0], "dt": 0.1,
                    "increment_bounds": (1.0, 0.1)},
        transient=6.0, figures={"path": 19},
        description="Kinematic bicycle on y = 2 sin(2 pi x / 40) at 5 m/s (cf. paper Fig. 19)",
        figure_note="in place of paper Fig. {num}, CarSim",
    )


