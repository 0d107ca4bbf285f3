"""A new controller, registered by name and compared with ``ibvs`` on the paper's case.

The controller is a joint-space PD with gravity compensation toward the IBVS target: the joint
step that would remove the image error to first order (Eq. 6, ``s_d - s = J_s dq*``) is the
spring's extension, the joints are damped, and gravity is compensated (Eq. 1):

    dq*  = J_s(q)^+ (s_d - s)                 (least squares, rad)
    tau  = sat( K_p dq* - K_d dq + G(q) )     (N m, saturated at the torque limits)

No model of M or C and no force control (like ``ibvs``), so its force metrics show what the
force-aware controllers add.

Run: ``python examples/custom_controller.py [SCENARIO]`` (default: two_link_paper).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np

import vampc


@dataclass(frozen=True)
class JointPDParams:
    """Gains (every field has a default, as the controller registry requires).

    Attributes:
        kp_Nm_per_rad: Joint stiffness K_p, N m/rad.
        kd_Nm_s_per_rad: Joint damping K_d, N m s/rad.
    """

    kp_Nm_per_rad: float = 60.0
    kd_Nm_s_per_rad: float = 20.0


@vampc.register_controller
class JointPDController(vampc.Controller):
    """``tau = sat(K_p J_s^+ (s_d - s) - K_d dq + G(q))`` at the plant rate."""

    name = "joint_pd"
    Params = JointPDParams
    params: JointPDParams

    def step(self, obs: vampc.Observation) -> vampc.ControlOutput:
        """One call: the torque from the last camera frame and the joint sensors."""
        robot, features, p = self.context.robot, self.context.features, self.params
        s_error_px = obs.desired_features_px - obs.features_px  # s_d - s, px
        jacobian_px_per_rad = features.jacobian(obs.q)  # J_s, Eq. 6
        dq_target_rad = np.linalg.lstsq(jacobian_px_per_rad, s_error_px, rcond=None)[0]
        torque_Nm = (
            p.kp_Nm_per_rad * dq_target_rad
            - p.kd_Nm_s_per_rad * obs.dq
            + robot.gravity_torque(obs.q)  # G(q), Eq. 1
        )
        limit_Nm = self.context.torque_limit_Nm
        return vampc.ControlOutput(torque_Nm=np.clip(torque_Nm, -limit_Nm, limit_Nm))


ROWS = (
    ("convergence_time_s", "approach convergence time [s]"),
    ("image_rms_error_px", "image RMS error after approach [px]"),
    ("peak_normal_force_N", "peak normal force [N]"),
    ("max_commanded_torque_Nm", "max |commanded torque| [N m]"),
    ("torque_limit_violation_Nm", "torque limit violation [N m]"),
)


def cell(value: object) -> str:
    """A metric as table text (``n/a`` for None, e.g. never converged)."""
    return "n/a" if value is None else f"{value:.4g}"


def main(scenario_name: str = "two_link_paper") -> None:
    """Run ``ibvs`` and ``joint_pd`` on the scenario and print their metrics side by side."""
    scenario = vampc.load_scenario(scenario_name)
    print("registered controllers:", ", ".join(vampc.controller_names()))
    names = ("ibvs", JointPDController.name)
    metrics = {}
    for name in names:  # the same scenario, the same seed: only the controller differs
        log = vampc.simulate(scenario, name)
        metrics[name] = vampc.compute_metrics(log, scenario)
    width = max(len(label) for _, label in ROWS)
    print(f"{scenario.name}: " + " vs ".join(names))
    print(f"{'metric':<{width}}  " + "  ".join(f"{n:>10}" for n in names))
    for key, label in ROWS:
        print(f"{label:<{width}}  " + "  ".join(f"{cell(metrics[n][key]):>10}" for n in names))


if __name__ == "__main__":
    main(*sys.argv[1:2])
