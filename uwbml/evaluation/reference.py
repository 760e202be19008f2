"""Published numbers the generator is compared against (with their sources)."""

from __future__ import annotations

__all__ = ["THESIS_TABLE_3_3", "P3_TABLE_3", "P3_TABLE_2", "P3_OBSTACLE_MATERIAL", "THESIS_ENERGY_UJ"]

#: Flueratoru 2023 thesis, Table 3.3 (= P2): ranging error after P2's linear calibration,
#: 6.5 GHz, 1-10 m; (mean, std, IQR) in metres
THESIS_TABLE_3_3 = {
    "dw1000": {"los": (0.00, 0.05, 0.07), "drywall": (-0.01, 0.09, 0.10), "concrete": (0.44, 0.07, 0.14), "human": (0.60, 0.26, 0.46)},
    "3db": {"los": (0.02, 0.07, 0.09), "drywall": (-0.04, 0.08, 0.12), "concrete": (0.46, 0.14, 0.19), "human": (0.55, 0.32, 0.29)},
}

#: P3 (Flueratoru et al., WiNTECH'22) Table 3: CIR statistics averaged over all locations
#: (~50/50 LOS/NLOS, nine indoor spaces): N_p, first-to-last significant peak (ns), energy (-),
#: mean excess delay (ns), RMS delay spread (ns)
P3_TABLE_3 = {
    "dw3000": {"n_peaks": 3, "first_last_ns": 11.2, "energy": 2.4, "med_ns": 13.5, "rms_ns": 21.7},
    "tdsr": {"n_peaks": 2, "first_last_ns": 5.3, "energy": 1.6, "med_ns": 8.2, "rms_ns": 3.0},
    "3db": {"n_peaks": 5, "first_last_ns": 24.4, "energy": 8.5, "med_ns": 13.3, "rms_ns": 13.8},
}

#: P3 Table 2: median distance error (m) per obstacle; "DW" is the DW3000
P3_TABLE_2 = {
    "dw3000": {"los": 0.06, "tv_screen": 0.45, "fridge": 0.31, "door": 0.10, "pillar": 0.57, "half_wall": 0.08},
    "tdsr": {"los": 0.00, "tv_screen": 0.22, "fridge": 0.33, "door": 0.08, "pillar": 0.28, "half_wall": 0.01},
    "3db": {"los": -0.02, "tv_screen": 1.89, "fridge": 0.00, "door": -0.23, "pillar": 0.42, "half_wall": 0.05},
}

#: how P3's obstacles map onto uwbml materials (our modelling choice)
P3_OBSTACLE_MATERIAL = {
    "tv_screen": "metal",
    "fridge": "metal",
    "door": "wood",
    "pillar": "concrete",
    "half_wall": "drywall",
}

#: thesis sec. 3.2.3: radio energy per SS-TWR exchange of the tag (uJ)
THESIS_ENERGY_UJ = {"dw1000": 180.0, "3db": 28.0}

#: P4 TABLE II (Flueratoru et al., IPIN 2021): residual-based labelling at the optimum h,
#: (N, Q%) -> (LOS %, NLOS %, balanced %, classified instances %)
P4_TABLE_II = {
    (5, 30): (68.2, 98.7, 83.4, 37.6), (5, 50): (66.8, 82.1, 74.4, 40.2),
    (6, 30): (68.3, 98.9, 83.6, 29.3), (6, 50): (72.0, 76.5, 74.2, 39.6),
    (7, 30): (64.7, 84.5, 74.6, 34.6), (7, 50): (62.4, 79.5, 70.9, 37.6),
    (8, 30): (74.4, 81.1, 77.7, 32.8), (8, 50): (69.9, 73.3, 71.6, 38.1),
    (9, 30): (70.2, 79.2, 74.7, 36.8), (9, 50): (66.0, 72.5, 69.2, 35.2),
}
#: P4 TABLE III: localization error (m), (N, Q%) -> {method: (mean, std)}
P4_TABLE_III = {
    (5, 30): {"none": (0.14, 0.27), "p4": (0.07, 0.06)}, (5, 50): {"none": (0.20, 0.39), "p4": (0.11, 0.14)},
    (6, 30): {"none": (0.11, 0.08), "p4": (0.06, 0.04)}, (6, 50): {"none": (0.19, 0.31), "p4": (0.10, 0.17)},
    (7, 30): {"none": (0.14, 0.30), "p4": (0.07, 0.05)}, (7, 50): {"none": (0.21, 0.64), "p4": (0.08, 0.07)},
    (8, 30): {"none": (0.14, 0.36), "p4": (0.06, 0.05)}, (8, 50): {"none": (0.22, 0.67), "p4": (0.08, 0.06)},
    (9, 30): {"none": (0.13, 0.35), "p4": (0.05, 0.04)}, (9, 50): {"none": (0.20, 0.64), "p4": (0.07, 0.14)},
}
#: P4 sec. V-B / Fig. 7: the self-labelled RF reaches NLOS accuracy "slightly" above 90 % and
#: LOS above 95 % for every N (no table of the values is given)
P4_RF_ACCURACY_PCT = {"nlos_min": 90.0, "los_min": 95.0}
#: P4 sec. V-A: the chosen KDE bandwidth (m)
P4_BANDWIDTH_M = {5: 0.04, 6: 0.04, 7: 0.04, 8: 0.04, 9: 0.03}
