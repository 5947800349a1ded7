#!/usr/bin/env python3
"""Score dekf-slam and MRPT kf-slam with the same code (called by compare.sh).

    evaluate.py OUTDIR SCENARIO... [--seeds SEED_DIR...]

SEED_DIRS (relative to OUTDIR) are extra runs of the same scenarios with other random seeds,
accuracy only (no timing).

Per scenario directory OUTDIR/SCENARIO (written by compare.sh):
  NAME.rawlog_ground_truth.txt             simul-landmarks landmarks: x y z type n 0 ID
  NAME.rawlog_ground_truth_robot_path.txt  one row per rawlog step: x y z yaw pitch roll
  dekf/trajectory.tum, dekf/landmarks.csv, dekf/summary.json
  kfslam.log            kf-slam stdout ("Mean pose: (x,y,phi)" per step, CTimeLogger report)
  kfslam/data_association.log   kf-slam: per observation, its index in the SLAM map
  kfslam_landmarks.txt  kfslam_dump scene: "slam_index x y" from kf-slam's last 3D scene
  rawlog_ids.txt        kfslam_dump ids: "sf_index obs_index landmark_id"
  *_wall_ns.txt         wall time of each run (full rawlog and 2-step start-up rawlog)

Step alignment (ground truth is matched by step index, the rawlog's timestamps are wall clock):
simul-landmarks writes (SF_j, action_j) per step j; SF_j is taken at true pose j. dekf-slam
writes one pose per SF (pose j <-> GT row j). kf-slam reads (action, SF) pairs, so its step k
is (action_k, SF_k+1) and its pose k <-> GT row k+1; SF_0 is never used by kf-slam. Both are
scored over the same GT rows 1..N-1.
"""
import json
import math
import os
import re
import statistics
import sys


def rows(path, comment="%#"):
    out = []
    with open(path) as f:
        for line in f:
            s = line.strip()
            if not s or s[0] in comment:
                continue
            out.append(s.split())
    return out


def gt_path(path):
    return [(float(r[0]), float(r[1])) for r in rows(path)]


def gt_landmarks(path):
    # x y z type n 0 ID  (ID is the last column)
    return {int(float(r[-1])): (float(r[0]), float(r[1])) for r in rows(path)}


def path_error(est, gt, offset):
    """est[k] <-> gt[k + offset]; mean and max 2D distance over GT rows 1..N-1."""
    d = []
    for j in range(1, len(gt)):
        k = j - offset
        if k < 0 or k >= len(est):
            raise SystemExit(f"evaluate.py: no estimate for GT step {j}")
        d.append(math.dist(est[k], gt[j]))
    return statistics.fmean(d), max(d), len(d)


def align_se2(pairs):
    """Rigid 2D (rotation + translation) least-squares fit of est to gt: [(e, g)] -> function."""
    n = len(pairs)
    cex = sum(e[0] for e, _ in pairs) / n
    cey = sum(e[1] for e, _ in pairs) / n
    cgx = sum(g[0] for _, g in pairs) / n
    cgy = sum(g[1] for _, g in pairs) / n
    sc = ss = 0.0
    for (ex, ey), (gx, gy) in pairs:
        ex, ey, gx, gy = ex - cex, ey - cey, gx - cgx, gy - cgy
        sc += ex * gx + ey * gy
        ss += ex * gy - ey * gx
    th = math.atan2(ss, sc)
    c, s_ = math.cos(th), math.sin(th)
    return lambda p: (cgx + c * (p[0] - cex) - s_ * (p[1] - cey),
                      cgy + s_ * (p[0] - cex) + c * (p[1] - cey))


def aligned_mean(pairs):
    """Mean distance after the best SE(2) fit (removes the unobservable global frame)."""
    f = align_se2(pairs)
    return statistics.fmean(math.dist(f(e), g) for e, g in pairs)


def path_error_aligned(est, gt, offset):
    return aligned_mean([(est[j - offset], gt[j]) for j in range(1, len(gt))])


def landmark_error_aligned(est, gt):
    return aligned_mean([(p, gt[i]) for i, p in est.items() if i in gt])


def landmark_error(est, gt):
    """est: {id: (x, y)}; mean 2D distance to the GT landmark with the same ID."""
    d = [math.dist(p, gt[i]) for i, p in est.items() if i in gt]
    missing = [i for i in est if i not in gt]
    if missing:
        raise SystemExit(f"evaluate.py: estimated landmark IDs not in ground truth: {missing}")
    return (statistics.fmean(d) if d else float("nan")), len(d)


UNITS = {"ps": 1e-12, "ns": 1e-9, "us": 1e-6, "ms": 1e-3, "s": 1.0}


def to_seconds(tok):
    m = re.fullmatch(r"([0-9.eE+-]+)(ps|ns|us|ms|s)", tok)
    if not m:
        raise ValueError(tok)
    return float(m.group(1)) * UNITS[m.group(2)]


def read_ns(path):
    """Minimum wall time [s] of the runs listed in path, or None if not measured."""
    if not os.path.exists(path):
        return None
    with open(path) as f:
        v = [int(x) for x in f.read().split()]
    return min(v) * 1e-9 if v else None


def per_step(full, startup, steps):
    return None if full is None or startup is None else 1e3 * (full - startup) / steps


def fmt_wall(t):
    """'per-step (full s / 2-step s)'; a per-step value below 0 means: lost in start-up noise."""
    if t["wall_ms"] is None:
        return "n/a"
    v = f"{t['wall_ms']:.3f}" if t["wall_ms"] > 0 else "~0 (noise)"
    return f"{v} ({t['wall_s']:.2f} s / {t['wall0_s']:.2f} s)"


def scenario(out, s):
    d = os.path.join(out, s)
    name = open(os.path.join(d, "name.txt")).read().strip()
    gtp = gt_path(os.path.join(d, f"{name}.rawlog_ground_truth_robot_path.txt"))
    gtl = gt_landmarks(os.path.join(d, f"{name}.rawlog_ground_truth.txt"))
    n = len(gtp)
    res = {"scenario": s, "gt_steps": n, "gt_landmarks": len(gtl)}

    # ---- dekf-slam ----
    traj = [(float(r[1]), float(r[2])) for r in rows(os.path.join(d, "dekf", "trajectory.tum"))]
    lms = {}
    with open(os.path.join(d, "dekf", "landmarks.csv")) as f:
        header = f.readline().strip().split(",")
        ix, iy, iid = header.index("x"), header.index("y"), header.index("id")
        for line in f:
            c = line.strip().split(",")
            if len(c) == len(header):
                lms[int(c[iid])] = (float(c[ix]), float(c[iy]))
    summ = json.load(open(os.path.join(d, "dekf", "summary.json")))
    pe, pmax, npe = path_error(traj, gtp, 0)
    le, nle = landmark_error(lms, gtl)
    frames = summ["frames"]
    st = summ.get("stage_times", {})
    wall = read_ns(os.path.join(d, "dekf_wall_ns.txt"))
    wall0 = read_ns(os.path.join(d, "dekf_startup_wall_ns.txt"))
    res["dekf"] = {
        "steps": frames, "path_err": pe, "path_max": pmax, "path_n": npe,
        "lm_err": le, "lm_n": nle,
        "own_ms": summ["time_per_step_ms"],
        "own_what": "backend time / frame (summary.json time_per_step_ms)",
        "front_back_ms": 1e3 * (st.get("frontend_s", 0.0) + st.get("backend_s", 0.0)) / frames,
        "wall_ms": per_step(wall, wall0, frames - 2), "wall_s": wall, "wall0_s": wall0,
        "path_al": path_error_aligned(traj, gtp, 0), "lm_al": landmark_error_aligned(lms, gtl),
        "self_lm_err": summ.get("landmark_error_mean_m"),
        "self_path_err": summ.get("robot_error_mean_m"),
    }

    # ---- kf-slam ----
    log = open(os.path.join(d, "kfslam.log")).read()
    poses = [(float(a), float(b)) for a, b in
             re.findall(r"Mean pose: \(([-0-9.eE+]+),([-0-9.eE+]+),", log)]
    # Landmark index -> ID: kf-slam's data-association log lists, per step, each observation
    # of SF_k+1 with the SLAM index it updated or created; the rawlog gives that observation's ID.
    da = [r for r in rows(os.path.join(d, "kfslam", "data_association.log"))]
    ids = [r for r in rows(os.path.join(d, "rawlog_ids.txt")) if int(r[0]) >= 1]
    if len(da) != len(ids):
        raise SystemExit(f"evaluate.py: {s}: kf-slam DA log has {len(da)} lines, "
                         f"rawlog SF_1.. has {len(ids)} observations")
    idx2id = {}
    for a, b in zip(da, ids):
        if int(a[1]) != int(b[1]):
            raise SystemExit(f"evaluate.py: {s}: DA log / rawlog observation order differ")
        slam_idx, lm_id = int(a[2]), int(b[2])
        if slam_idx < 0:
            continue
        if idx2id.setdefault(slam_idx, lm_id) != lm_id:
            raise SystemExit(f"evaluate.py: {s}: SLAM landmark {slam_idx} seen with IDs "
                             f"{idx2id[slam_idx]} and {lm_id}")
    klms = {}
    for r in rows(os.path.join(d, "kfslam_landmarks.txt")):
        klms[idx2id[int(r[0])]] = (float(r[1]), float(r[2]))
    kpe, kpmax, knpe = path_error(poses, gtp, 1)
    kle, knle = landmark_error(klms, gtl)
    m = re.search(r"^KF:complete_step\s+(\d+)\s+(\S+)\s+(\S+)\s+(\S+)\s+(\S+)", log, re.M)
    ksteps = len(poses)
    kwall = read_ns(os.path.join(d, "kfslam_wall_ns.txt"))
    kwall0 = read_ns(os.path.join(d, "kfslam_startup_wall_ns.txt"))
    m_self = re.search(r"Mean Error: ([0-9.eE+-]+) meters", log)
    res["kfslam"] = {
        "steps": ksteps, "path_err": kpe, "path_max": kpmax, "path_n": knpe,
        "lm_err": kle, "lm_n": knle,
        "own_ms": 1e3 * to_seconds(m.group(3)) if m else float("nan"),
        "own_what": "CTimeLogger KF:complete_step mean (enable_profiler)",
        "front_back_ms": None,
        "wall_ms": per_step(kwall, kwall0, ksteps - 1), "wall_s": kwall, "wall0_s": kwall0,
        "path_al": path_error_aligned(poses, gtp, 1), "lm_al": landmark_error_aligned(klms, gtl),
        "self_lm_err": float(m_self.group(1)) if m_self else None,
        "self_path_err": None,
    }
    return res


def fmt(x, p=4):
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{p}f}"


def main():
    args = sys.argv[1:]
    seeds = []
    if "--seeds" in args:
        k = args.index("--seeds")
        args, seeds = args[:k], args[k + 1:]
    if len(args) < 2:
        raise SystemExit(__doc__)
    out, scen = args[0], args[1:]
    res = [scenario(out, s) for s in scen]
    L = []
    L.append("| Scenario | Tool | Steps | Landmarks mapped / GT | Path error mean [m] | Path error max [m] "
             "| Landmark error mean [m] | Time/step, own timer [ms] | Time/step from wall [ms] (full / 2-step run) "
             "| Path error, SE(2)-aligned [m] | Landmark error, SE(2)-aligned [m] |")
    L.append("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in res:
        for tool, label in (("dekf", "dekf-slam"), ("kfslam", "MRPT kf-slam")):
            t = r[tool]
            L.append(f"| {r['scenario']} | {label} | {t['steps']} | {t['lm_n']} / {r['gt_landmarks']} "
                     f"| {fmt(t['path_err'])} | {fmt(t['path_max'])} | {fmt(t['lm_err'])} "
                     f"| {fmt(t['own_ms'])} | {fmt_wall(t)} | {fmt(t['path_al'])} | {fmt(t['lm_al'])} |")
    L.append("")
    L.append("Own timer: dekf-slam = summary.json `time_per_step_ms` (backend per frame); "
             "kf-slam = CTimeLogger `KF:complete_step` mean. Wall: (min wall time of the full run "
             "- min wall time of a 2-step run of the same world) / (steps - 1), both tools; it includes "
             "rawlog reading, logging and output files, and start-up noise (~0.1-0.3 s on a busy "
             "machine) swamps sub-0.3 ms/step differences.")
    L.append("Path error over the same ground-truth steps 1..N-1 (kf-slam never sees step 0's "
             "observation); landmark error over each tool's mapped landmarks, matched by ID. "
             "SE(2)-aligned: after the best rigid 2D fit to the ground truth (diagnostic only).")
    L.append("")
    L.append("| Scenario | dekf path <= kf-slam | dekf landmarks <= kf-slam | dekf own time <= kf-slam | "
             "dekf wall time <= kf-slam | dekf front+back [ms/step] | self-reported landmark error "
             "dekf / kf-slam [m] |")
    L.append("|---|---|---|---|---|---|---|")
    ok_all = True
    for r in res:
        a, b = r["dekf"], r["kfslam"]
        checks = [a["path_err"] <= b["path_err"], a["lm_err"] <= b["lm_err"], a["own_ms"] <= b["own_ms"],
                  None if a["wall_ms"] is None or b["wall_ms"] is None else a["wall_ms"] <= b["wall_ms"]]
        ok_all &= all(c is not False for c in checks)
        yn = ["n/a" if c is None else "yes" if c else "**NO**" for c in checks]
        L.append(f"| {r['scenario']} | {yn[0]} | {yn[1]} | {yn[2]} | {yn[3]} "
                 f"| {fmt(a['front_back_ms'])} | {fmt(a['self_lm_err'])} / {fmt(b['self_lm_err'])} |")
    L.append("")
    L.append("Result: " + ("dekf-slam is no worse on every metric." if ok_all else
                           "dekf-slam is worse on at least one metric (see **NO**)."))
    if seeds:
        sres = [scenario(out, s) for s in seeds]
        L.append("")
        L.append("Other random seeds (same scenarios, accuracy only; [m]):")
        L.append("")
        L.append("| Run | path dekf | path kf-slam | landmarks dekf | landmarks kf-slam "
                 "| aligned path dekf | aligned path kf-slam | aligned landmarks dekf | aligned landmarks kf-slam |")
        L.append("|---|---|---|---|---|---|---|---|---|")
        for r in sres:
            a, b = r["dekf"], r["kfslam"]
            L.append(f"| {r['scenario']} | {fmt(a['path_err'])} | {fmt(b['path_err'])} | {fmt(a['lm_err'])} "
                     f"| {fmt(b['lm_err'])} | {fmt(a['path_al'])} | {fmt(b['path_al'])} | {fmt(a['lm_al'])} "
                     f"| {fmt(b['lm_al'])} |")
        groups = {}
        for r in res + sres:
            groups.setdefault(r["scenario"].split("/")[-1].split("-")[0], []).append(r)
        L.append("")
        L.append("| Scenario (all seeds) | runs | mean path dekf / kf-slam | dekf path <= kf-slam "
                 "| mean landmarks dekf / kf-slam | dekf landmarks <= kf-slam "
                 "| mean aligned path dekf / kf-slam | mean aligned landmarks dekf / kf-slam |")
        L.append("|---|---|---|---|---|---|---|---|")
        for g, rs in groups.items():
            mp = [statistics.fmean(r[t]["path_err"] for r in rs) for t in ("dekf", "kfslam")]
            ml = [statistics.fmean(r[t]["lm_err"] for r in rs) for t in ("dekf", "kfslam")]
            wp = sum(r["dekf"]["path_err"] <= r["kfslam"]["path_err"] for r in rs)
            wl = sum(r["dekf"]["lm_err"] <= r["kfslam"]["lm_err"] for r in rs)
            ap = [statistics.fmean(r[t]["path_al"] for r in rs) for t in ("dekf", "kfslam")]
            al = [statistics.fmean(r[t]["lm_al"] for r in rs) for t in ("dekf", "kfslam")]
            L.append(f"| {g} | {len(rs)} | {fmt(mp[0])} / {fmt(mp[1])} | {wp} of {len(rs)} "
                     f"| {fmt(ml[0])} / {fmt(ml[1])} | {wl} of {len(rs)} "
                     f"| {fmt(ap[0])} / {fmt(ap[1])} | {fmt(al[0])} / {fmt(al[1])} |")
    print("\n".join(L))


if __name__ == "__main__":
    main()
