"""The paper's published numbers, for side-by-side comparison (degrees, %, Hz, ...)."""

from __future__ import annotations

#: Table "table:model validation": RMSE/MAE of theta and phi (deg) per experiment.
MODEL_VALIDATION = {
    "EXP#1": {"theta_rmse": 0.35, "theta_mae": 0.34, "phi_rmse": 0.53, "phi_mae": 0.48},
    "EXP#2": {"theta_rmse": 0.82, "theta_mae": 0.66, "phi_rmse": 0.27, "phi_mae": 0.24},
    "EXP#3": {"theta_rmse": 0.45, "theta_mae": 0.42, "phi_rmse": 6.46, "phi_mae": 6.18},
    "EXP#4": {"theta_rmse": 0.69, "theta_mae": 0.61, "phi_rmse": 13.64, "phi_mae": 11.43},
}
#: the "% Error" row (RMSE and MAE relative to the amplitude, averaged over the experiments)
MODEL_VALIDATION_PCT = {"theta_rmse": 4.95, "theta_mae": 4.01, "phi_rmse": 2.17,
                        "phi_mae": 1.76}

#: Table "track error" (no load): NMPC and PID, theta/phi RMSE and ME (deg).
TRACK_ERROR = {
    ("nmpc", "circle"): (0.48, 1.79, 3.77, 9.34),
    ("nmpc", "star"): (1.02, 3.37, 5.81, 23.58),
    ("nmpc", "square"): (0.87, 2.54, 4.06, 13.55),
    ("pid", "circle"): (0.59, 2.10, 4.75, 13.21),
    ("pid", "star"): (1.20, 4.37, 6.44, 27.63),
    ("pid", "square"): (1.07, 3.3, 5.84, 18.94),
}
#: averaged NMPC-over-PID improvements (%): theta RMSE, theta ME, phi RMSE, phi ME
IMPROVEMENT = {
    "no load": (17.4, 20.1, 20.3, 24.1),
    "under load": (17.9, 26.7, 18.1, 20.8),
    "airflow": (20.4, 36.4, 13.2, 19.6),
}

#: Table "robot_compar1", the paper's own row
OUR_ROW_PAPER = {"motion_range_deg": 50.0, "dimension_cm": "17*9", "frequency_Hz": 0.04,
                 "max_load_kg": 0.2}
#: Table "mini_wrist"
MINI = {"motion_range_deg": 40.0, "bandwidth_Hz": 0.03, "dimensions_mm": (70.0, 45.0),
        "mass_g": 58.5, "theta_rmse_improvement_pct": 21.1, "phi_rmse_improvement_pct": 19.4}
#: Workspace and bandwidth claims
WORKSPACE_THETA_MAX_DEG = 50.0
BANDWIDTH_HZ = 0.04

# ----------------------------------------------------------------------- the paper's text
#: Section V-B's text: the "% Error" it states for theta RMSE / MAE and phi RMSE / MAE,
#: against its own table (MODEL_VALIDATION_PCT)
MODEL_VALIDATION_TEXT_PCT = {"theta_rmse": 7.39, "theta_mae": 6.07, "phi_rmse": 4.31,
                             "phi_mae": 2.91}
#: Section V-B's text: phi MAE (deg) of EXP#3 and EXP#4, and the % of the maximum amplitude
#: it gives for each (the table's phi MAEs are in MODEL_VALIDATION)
EXP_PHI_MAE_TEXT = {"EXP#3": (6.4, 3.2), "EXP#4": (11.6, 3.2)}
#: Section III's text: "maximum diameter of 90 mm" (Table "para": plate radius r = 50 mm)
MAX_DIAMETER_TEXT_MM = 90.0
PLATE_RADIUS_TABLE_MM = 50.0
#: Table "robot_compar1": the full wrist's overall length x width (mm), from "17*9" cm
FULL_DIMENSIONS_MM = (170.0, 90.0)
