"""The numbers the paper publishes (Kim, Elango, Malyuta, Açıkmeşe; section 4, Tables 2 and 3).

Only meaningful beside runs of the 6-DoF rocket (model ``rocket6dof``): the keys are the metric
names :mod:`gps_casadi.evaluation.metrics` derives from that model's state groups
(``final_r`` = ‖r(t_f) − r_f‖ in U_L, ``final_w_deg`` = ‖ω(t_f) − ω_f‖ in °/U_T, ...).
"""

from __future__ import annotations

PAPER_MODEL = "rocket6dof"

# Table 2: means over the 36 validation and 100 test states; "proposed" = GPS, "imitation" = the baseline
TABLE2: dict[str, dict[str, dict[str, float]]] = {
    "validation": {
        "gps": {
            "cost": -1.8591,
            "max_violation": 0.0031,
            "final_r": 0.0050,
            "final_v": 0.0059,
            "final_q_euler_deg": 0.3074,
            "final_w_deg": 0.3748,
        },
        "imitation": {
            "cost": -1.8648,
            "max_violation": 0.0615,
            "final_r": 0.0240,
            "final_v": 0.0567,
            "final_q_euler_deg": 0.7400,
            "final_w_deg": 4.9455,
        },
    },
    "test": {
        "gps": {
            "cost": -1.8610,
            "max_violation": 0.0361,
            "final_r": 0.0081,
            "final_v": 0.0102,
            "final_q_euler_deg": 0.5536,
            "final_w_deg": 0.7976,
        },
        "imitation": {
            "cost": -1.8670,
            "max_violation": 0.2112,
            "final_r": 0.0315,
            "final_v": 0.0440,
            "final_q_euler_deg": 0.726,
            "final_w_deg": 4.072,
        },
    },
}

TABLE3_LIMIT = 50  # the paper's Table 3 counts a success within this many PTR iterations

# Table 3: PTR on the 100 test states, best of the 18 (w_nu, w_tr) pairs, success = converged within 50
TABLE3: dict[str, dict[str, float]] = {
    "gps": {"success_rate": 1.00, "n_success": 100, "n": 100, "mean": 2.20, "median": 2.0, "std": 0.40},
    "straight-line": {"success_rate": 0.93, "n_success": 93, "n": 100, "mean": 8.55, "median": 5.0, "std": 7.90},
}


def applies_to(model_name: str) -> bool:
    """Whether the published numbers describe this model (the paper's rocket only)."""
    return model_name == PAPER_MODEL
