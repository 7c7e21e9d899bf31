"""Published numbers of the paper, for comparison (docs/paper-notes.md: Table 3 lives in the prose
of Section IV.A; Table 5 did not survive)."""

#: Case-1 RMS errors over t ∈ [1, 15] s: e_x, e_y [m], e_1, e_2 [rad].
CASE1_RMS = {
    "CTC": {"e_x": 7.6694e-4, "e_y": 4.9986e-4, "e_1": 1.4204e-3, "e_2": 1.8633e-3},
    "SMC": {"e_x": 1.2397e-4, "e_y": 9.1699e-5, "e_1": 2.7125e-4, "e_2": 2.8427e-4},
    "NFTSMC": {"e_x": 1.2636e-5, "e_y": 8.1973e-6, "e_1": 2.3488e-5, "e_2": 3.1090e-5},
    "BIFTSMC": {"e_x": 1.3539e-8, "e_y": 1.1844e-8, "e_1": 3.8056e-8, "e_2": 3.9500e-8},
}
