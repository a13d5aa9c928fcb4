"""The paper's published figures that the tasks print beside ours (one source).

``TABLE2``: steps and time to converge per estimator in simulation (the paper's Table 2; its
threshold is not given). ``STEP_S``: the control period that Table 2 implies (time / steps,
0.58 s for every row).
"""

TABLE2 = {"r1": (58, 33.64), "sr1": (48, 27.84), "dfp": (32, 18.56), "bfgs": (22, 12.76)}
STEP_S = TABLE2["r1"][1] / TABLE2["r1"][0]


def table2_line() -> str:
    """Table 2 in one line: ``R1 58 / 33.64 s, SR1 48 / ...``."""
    return ", ".join(f"{k.upper()} {n} / {t:.2f} s" for k, (n, t) in TABLE2.items()) + "."
