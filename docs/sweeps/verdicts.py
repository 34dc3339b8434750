"""The barrier-safety verdicts of docs/robustness.md: every scene family, each run in-process.

    python docs/sweeps/verdicts.py default3 teams mass unseen moving rates free --workers 2 \
        --json runs/verdicts.json > runs/verdicts.md

Families (each a list of runs, 30 s simulated unless the scene says otherwise):
``default`` (default.yaml, L0-L3, seeds 1-10), ``default3`` (L0, L2, L3, seeds 1-3), ``teams``
(team.yaml, 2..16 followers, L0 and L2; ``teams_agents``: teams of 2..16 agents), ``mass``
(5, 20, 60 kg, L0 and L2), ``unseen``
(docs/sweeps/scenes, L0/L2/L3, seeds 1-3), ``moving`` (docs/sweeps/moving: a box crossing at
45, 90, 135 degrees and one head-on, 0.2-0.8 m/s), ``movingL2`` (the same at L2), ``faults``
(follower_1 silent or frozen at 5, 10, 15 s, L2; ``faults_follower_N`` for another follower),
``rates`` (20 and 50 Hz, L2, seeds 1-3; ``rates10``: seeds 1-10), ``free`` (no obstacles,
5/20/60 kg), ``ablation`` (default L0 and L2 seeds 1-2, a crossing and a head-on box, the
hexagon at L2), ``fresh`` (12 random scenes, :func:`fresh_scene`; ``freshN``: N of them;
``freshA-B``: scenes A to B, a draw of its own).
``KEY=VALUE`` arguments override the scenario of every run (as ``--set``).

Each table row is one family member over its seeds: how many were barrier-safe and
collision-free (cotransport_sim/safety.py), then the worst seed's h_d time below zero, min h_d,
h_v and h_omega time below zero, clearance, tracking RMSE, follower force variation, peak force,
saturation time, QP failures (steps the follower kept a barrier by priority), path deviation and
the reference governor's delay.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import random
import sys
import time

import yaml

from cotransport_sim.scenario import NOISE_LEVELS as NOISE

CROSSING = "docs/sweeps/moving/crossing.yaml"
HEAD_ON = "docs/sweeps/moving/head_on.yaml"
SPEED = "world.moving_obstacles.0.motion.speed"
HEADING = "world.moving_obstacles.0.motion.heading_deg"


def jobs(families: list[str]) -> list[tuple]:
    """(label, config, overrides, seed) of every run of ``families``."""
    out: list[tuple] = []
    if "default" in families:
        for lv in ("L0", "L1", "L2", "L3"):
            out += [(f"default {lv}", "config/default.yaml", NOISE[lv], s) for s in range(1, 11)]
    if "default3" in families:
        for lv in ("L0", "L2", "L3"):
            out += [(f"default {lv}", "config/default.yaml", NOISE[lv], s) for s in (1, 2, 3)]
    if "teams" in families:
        for lv in ("L0", "L2"):
            for n in (2, 3, 4, 6, 8, 10, 12, 16):  # followers (the team has n + 1 agents)
                ov = {**NOISE[lv], "team.followers": n}
                out.append((f"{n} followers {lv}", "config/team.yaml", ov, 1))
    if "teams_agents" in families:  # teams of 2..16 agents, the leader among them
        for lv in ("L0", "L2"):
            for n in (2, 3, 4, 6, 8, 10, 12, 16):
                ov = {**NOISE[lv], "team.followers": n - 1}
                out.append((f"{n - 1} followers {lv}", "config/team.yaml", ov, 1))
    if "mass" in families:
        for lv in ("L0", "L2"):
            for m in (5, 20, 60):
                ov = {**NOISE[lv], "load.mass": m}
                out.append((f"{m} kg {lv}", "config/default.yaml", ov, 1))
    if "unseen" in families:
        for lv in ("L0", "L2", "L3"):
            for sc in ("hexagon", "long_bar", "square_heavy_big_team", "triangle_light"):
                path = f"docs/sweeps/scenes/{sc}.yaml"
                out += [(f"{sc} {lv}", path, NOISE[lv], s) for s in (1, 2, 3)]
    for fam, noise in (("moving", "L0"), ("movingL2", "L2")):
        if fam in families:
            for v in (0.2, 0.35, 0.5, 0.65, 0.8):
                for h in (45, 90, 135):
                    ov = {**NOISE[noise], SPEED: v, HEADING: h}
                    out.append((f"crossing {h} deg {v} m/s {noise}", CROSSING, ov, 1))
                ov = {**NOISE[noise], SPEED: v}
                out.append((f"head-on {v} m/s {noise}", HEAD_ON, ov, 1))
    for who in ("follower_1", "follower_2", "follower_3"):
        if f"faults_{who}" in families or ("faults" in families and who == "follower_1"):
            for at in (5, 10, 15):
                for mode in ("silent", "frozen"):
                    fault = [{"agent": who, "at_s": at, "mode": mode}]
                    ov = {**NOISE["L2"], "faults.agent_failures": fault}
                    out.append((f"{who} {mode} at {at} s L2", "config/default.yaml", ov, 1))
    for fam, seeds in (("rates", (1, 2, 3)), ("rates10", range(1, 11))):
        if fam in families:
            for hz in (20, 50):
                ov = {**NOISE["L2"], "timing.control_hz": hz}
                out += [(f"{hz} Hz L2", "config/default.yaml", ov, s) for s in seeds]
    if "ablation" in families:  # the suite of docs/sweeps/ablation.sh's table, short
        for lv in ("L0", "L2"):
            out += [(f"default {lv}", "config/default.yaml", NOISE[lv], s) for s in (1, 2)]
        ov = {SPEED: 0.35, HEADING: 90}
        out.append(("crossing 90 deg 0.35 m/s L0", CROSSING, ov, 1))
        out.append(("head-on 0.5 m/s L0", HEAD_ON, {SPEED: 0.5}, 1))
        out.append(("hexagon L2", "docs/sweeps/scenes/hexagon.yaml", NOISE["L2"], 1))
    for fam in families:
        if fam.startswith("fresh"):  # fresh, fresh24, fresh49-96: random scenes, each its seed
            first, _, last = fam[5:].rpartition("-")
            for k in range(int(first or 1), int(last or 12) + 1):
                level, ov = fresh_scene(k)
                out.append((f"fresh {k} {level}", "config/team.yaml", {**NOISE[level], **ov}, k))
    if "free" in families:
        for m in (5, 20, 60):
            ov = {"load.mass": m, "world.obstacles": [], "world.moving_obstacles": []}
            out.append((f"free {m} kg", "config/default.yaml", ov, 1))
    return out


def _polygon(n: int, radius: float, turn: float) -> list[list[float]]:
    """A regular n-gon about the origin (its centroid)."""
    step = 2.0 * math.pi / n
    angles = [turn + i * step for i in range(n)]
    return [[radius * math.cos(a), radius * math.sin(a)] for a in angles]


def fresh_scene(k: int) -> tuple[str, dict]:
    """Scene ``k`` of the ``fresh`` family (its noise level and its overrides of
    config/team.yaml): drawn from ``random.Random(k)``, never looked at before it is run, so
    that nothing can be tuned to it. default.yaml's circle (radius 3 m, 30 s) with a load of
    a random shape (a rectangle 0.6-1.4 x 0.5-1.0 m, or a regular triangle, pentagon or
    hexagon 0.45-0.7 m in radius) and mass (5-60 kg), a generated team of 2-10 followers, two
    or three static obstacles (square posts 0.3-0.5 m or walls 0.4-0.8 m long at any angle)
    within 0.5 m of the course, at least 1.2 rad apart and 0.9 rad from the start either way;
    in half the scenes a 0.4-0.6 m box crossing the course at 0.15-0.5 m/s from any heading
    when the reference gets there (at least 2 m from the load's start for the first 3 s); and
    a noise level L0-L3."""
    rng = random.Random(k)
    center, radius, period = (0.0, 3.0), 3.0, 30.0

    def on_course(phi: float, off: float) -> tuple[float, float]:
        r = radius + off
        return center[0] + r * math.cos(phi), center[1] + r * math.sin(phi)

    if rng.random() < 0.5:
        w, h = rng.uniform(0.6, 1.4), rng.uniform(0.5, 1.0)
        shape = {"type": "rectangle", "width": round(w, 3), "height": round(h, 3)}
    else:
        n = rng.choice((3, 5, 6))
        points = _polygon(n, rng.uniform(0.45, 0.7), rng.uniform(0.0, 1.0))
        shape = {"type": "polygon", "points": points}
    start = -0.5 * math.pi
    angles: list[float] = []
    count = rng.choice((2, 3))
    while len(angles) < count:
        phi = start + rng.uniform(0.9, 2.0 * math.pi - 0.9)
        if all(abs(phi - a) >= 1.2 for a in angles):
            angles.append(phi)
    obstacles = []
    for phi in angles:
        x, y = on_course(phi, rng.uniform(-0.5, 0.5))
        turn = rng.uniform(0.0, math.pi)
        if rng.random() < 0.5:
            side = rng.uniform(0.3, 0.5)
            pts = _polygon(4, side / math.sqrt(2.0), turn)
            corners = [[round(x + px, 4), round(y + py, 4)] for px, py in pts]
            obstacles.append({"type": "polygon", "points": corners})
        else:
            half = 0.5 * rng.uniform(0.4, 0.8)
            dx, dy = half * math.cos(turn), half * math.sin(turn)
            pts = [[round(x - dx, 4), round(y - dy, 4)], [round(x + dx, 4), round(y + dy, 4)]]
            obstacles.append({"type": "segment", "points": pts})
    moving = []
    if rng.random() < 0.5:
        half = 0.5 * rng.uniform(0.4, 0.6)
        box = [[-half, -half], [half, -half], [half, half], [-half, half]]
        while True:
            phi = start + rng.uniform(0.9, 2.0 * math.pi - 0.9)
            through = on_course(phi, 0.0)
            at_s = (phi - start) / (2.0 * math.pi) * period
            heading = math.radians(rng.uniform(0.0, 360.0))
            speed = rng.uniform(0.15, 0.5)
            # clear of the load at rest at the start (2 m from it for the first 3 s)
            early = [
                math.hypot(
                    through[0] + speed * math.cos(heading) * (t - at_s),
                    through[1] + speed * math.sin(heading) * (t - at_s),
                )
                for t in (0.0, 1.0, 2.0, 3.0)
            ]
            if all(abs(phi - a) >= 0.8 for a in angles) and min(early) >= 2.0:
                break
        motion = {
            "type": "crossing",
            "through": [round(v, 4) for v in through],
            "at_s": round(at_s, 3),
            "heading_deg": round(math.degrees(heading), 1),
            "speed": round(speed, 3),
        }
        moving.append({"shape": {"type": "polygon", "points": box}, "motion": motion})
    overrides = {
        "load.shape": shape,
        "load.mass": round(rng.uniform(5.0, 60.0), 1),
        "team.followers": rng.randint(2, 10),
        "world.obstacles": obstacles,
        "world.moving_obstacles": moving,
    }
    return rng.choice(("L0", "L1", "L2", "L3")), overrides


EXTRA: dict = {}


def run(job: tuple) -> dict:
    """One run's verdict and the table's metrics."""
    from cotransport_sim.recording import compute_metrics
    from cotransport_sim.run import run_scenario
    from cotransport_sim.scenario import load_scenario

    label, config, overrides, seed = job
    sc = load_scenario(config, {**overrides, **EXTRA, "seed": seed})
    m = compute_metrics(run_scenario(sc))
    keys = (
        "barrier_safe collision_free h_d_violation_s min_h_d h_v_violation_s "
        "h_omega_violation_s min_clearance_m tracking_rmse_m max_follower_force_tv_nps "
        "peak_force_n saturation_s qp_failures path_deviation_max_m path_delay_max_s"
    ).split()
    return {"label": label, "seed": seed, **{k: m[k] for k in keys}, "why": m["safety_failures"]}


def table(results: list[dict]) -> str:
    """The markdown table: one row per label, the worst seed in each column."""
    rows = [
        "| scene | barrier-safe | collision-free | h_d<0 (s) | min h_d (m²) | h_v<0 (s) "
        "| h_ω<0 (s) | clearance (m) | RMSE (m) | follower TV (N/s) | peak (N) | sat. (s) "
        "| QP fail | path dev. max (m) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    groups: dict[str, list[dict]] = {}
    for r in results:
        groups.setdefault(r["label"], []).append(r)
    for label, rs in groups.items():
        n = len(rs)

        def worst(key, fn=max, rs=rs):
            return fn(r[key] if r[key] is not None else 0.0 for r in rs)

        rows.append(
            f"| {label} | {sum(r['barrier_safe'] for r in rs)}/{n} "
            f"| {sum(r['collision_free'] for r in rs)}/{n} "
            f"| {worst('h_d_violation_s'):.2f} | {worst('min_h_d', min):.4f} "
            f"| {worst('h_v_violation_s'):.2f} | {worst('h_omega_violation_s'):.2f} "
            f"| {worst('min_clearance_m', min):.3f} | {worst('tracking_rmse_m'):.3f} "
            f"| {worst('max_follower_force_tv_nps'):.1f} | {worst('peak_force_n'):.1f} "
            f"| {worst('saturation_s'):.2f} | {worst('qp_failures')} "
            f"| {worst('path_deviation_max_m'):.2f} |"
        )
    safe = sum(r["barrier_safe"] for r in results)
    free = sum(r["collision_free"] for r in results)
    rows.append("")
    rows.append(f"Barrier-safe {safe}/{len(results)}, collision-free {free}/{len(results)}.")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("items", nargs="+", help="families, and KEY=VALUE overrides")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--json", help="write every run's row here")
    args = p.parse_args(argv)
    for item in args.items:
        if "=" in item:
            key, value = item.split("=", 1)
            EXTRA[key] = yaml.safe_load(value)
    todo = jobs([i for i in args.items if "=" not in i])
    if not todo:
        p.error("no run: name at least one family")
    t0 = time.monotonic()
    with mp.get_context("fork").Pool(args.workers) as pool:
        results = pool.map(run, todo, chunksize=1)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=1)
    print(table(results))
    print(f"\n{len(results)} runs in {time.monotonic() - t0:.0f} s of wall time.", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
