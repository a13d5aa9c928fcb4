"""The paper's published figures that the tasks print beside ours (one source).

``TABLE4_S`` / ``TABLE4_NAME``: the extractors' time per frame (Table 4, N = 50) and the
paper's names for them.

``TABLE2``: steps and time to converge per estimator in simulation (the paper's Table 2; its
threshold is not given). ``STEP_S``: the control period that Table 2 implies (time / steps,
0.58 s for every row).
"""

TABLE2 = {"r1": (58, 33.64), "sr1": (48, 27.84), "dfp": (32, 18.56), "bfgs": (22, 12.76)}
STEP_S = TABLE2["r1"][1] / TABLE2["r1"][0]
#: the paper's Table 4: seconds per frame of each extractor at N = 50, and its names
TABLE4_S = {"thinning": 1.68, "kmeans": 0.98, "som": 0.38}
TABLE4_NAME = {"thinning": "OpenCV/thinning", "kmeans": "CL (k-means)", "som": "SOM"}


def step_text() -> str:
    """The control period in words: ``0.58 s per step (33.64 s / 58 steps)``."""
    n, t = TABLE2["r1"]
    return f"{STEP_S:.2f} s per step ({t:.2f} s / {n} steps)"


def table4_line() -> str:
    """Table 4 in one line: ``thinning 1.68 s, CL (k-means) 0.98 s, SOM 0.38 s``."""
    return ", ".join(f"{TABLE4_NAME[k].replace('OpenCV/', '')} {v:.2f} s"
                     for k, v in TABLE4_S.items())


def table2_line() -> str:
    """Table 2 in one line: ``R1 58 / 33.64 s, SR1 48 / ...``."""
    return ", ".join(f"{k.upper()} {n} / {t:.2f} s" for k, (n, t) in TABLE2.items()) + "."
