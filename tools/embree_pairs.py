#!/usr/bin/env python3
"""quadray against Embree in adjacent pairs, for hosts whose speed drifts.

The README's sequential rounds run Embree's `run.sh` and then `bench` on a scene a minute
apart, and on a host whose speed moves by 2x within minutes their ratio follows the host.
Here each pair is one Embree run and one quadray run back to back, the order swapped every
pair so that a steady trend falls on both alike, and the figure of record is the median of
the per-pair ratios (each tracer's best mode or kernel in that pair) rather than a ratio of
two bests taken at different moments.

    tools/embree_pairs.py --manifest ../shared/scenes/scenes.json [--only kitchen,bathroom]
        [--pairs 3] [--threads 1,2] [--embree-dir /tmp/embree-bench]
        [--bench target/release/examples/bench] [--modes single,packet4,packet8,packet16,stream]
        [--quality medium|high]

`--quality` picks both builds: medium (the default) is Embree's default build
(`RTC_BUILD_QUALITY_MEDIUM`) against `bench`'s default preset (balanced); high is Embree's
`--quality high` (its spatial-split build) against `--preset quality`.

Build both first: `cargo build --release --example bench` and embree-bench's `build.sh`
(see ../shared/tools/embree-bench/README.md). Prints one JSON line per pair and one
summary line per scene and thread count on stdout; progress goes to stderr.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile


def fmt(v):
    return ",".join(str(x) for x in v)


def json_lines(text):
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line.startswith("{"):
            out.append(json.loads(line))
    return out


def run(cmd, env=None):
    """stdout of `cmd`; a failure ends the script with its command and last lines of stderr."""
    res = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if res.returncode != 0:
        tail = "\n".join(res.stderr.strip().splitlines()[-5:])
        sys.exit(f"embree_pairs: {' '.join(cmd)} failed (exit {res.returncode}):\n{tail}")
    return res.stdout


def best_per_thread_count(lines, label):
    """For each (threads, field), the fastest line's figure and its `label` (mode or kernel)."""
    best = {}
    for j in lines:
        t = j["threads"]
        for f in ("primary_mrays", "shadow_mrays"):
            v = j.get(f)
            if v is not None and ((t, f) not in best or v > best[(t, f)][0]):
                best[(t, f)] = (v, j[label])
    return best


def thread_counts(s):
    """`--threads`: a comma-separated list of positive integers."""
    try:
        counts = [int(t) for t in s.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of integers: {s!r}")
    if not counts or min(counts) < 1:
        raise argparse.ArgumentTypeError(f"thread counts must be at least 1: {s!r}")
    return counts


# The quadray build set against each Embree build quality.
QUADRAY_PRESET = {"medium": "balanced", "high": "quality"}


def run_embree(args, scene, out_dir):
    cam = scene["camera"]
    cmd = [
        os.path.join(args.embree_dir, "run.sh"),
        os.path.join(os.path.dirname(args.manifest), scene["file"]),
        fmt(cam["eye"]),
        fmt(cam["target"]),
        fmt(cam["up"]),
        str(cam["vfov_deg"]),
        fmt(scene["light"]["position"]),
    ]
    env = dict(
        os.environ,
        NAME=scene["name"],
        MODES=args.modes,
        THREADS=fmt(args.threads),
        QUIET_MAX_WAIT="0",
        RETRIES="0",
        OUT_DIR=out_dir,
        BENCH_ARGS=f"--no-build-bench --no-fused --quality {args.quality}",
    )
    renders = [j for j in json_lines(run(cmd, env)) if j.get("type") == "render"]
    return best_per_thread_count(renders, "mode")


def run_quadray(args, scene):
    cmd = [
        args.bench,
        "--manifest",
        args.manifest,
        "--only",
        scene["name"],
        "--kernel",
        "all",
        "--threads",
        fmt(args.threads),
        "--preset",
        QUADRAY_PRESET[args.quality],
    ]
    # Lines without figures are widths this CPU lacks ("status": "not run").
    timed = [j for j in json_lines(run(cmd)) if "primary_mrays" in j]
    for j in timed:
        if j["depth_pixels_differing_from_mono"] != 0:
            sys.exit(f"{scene['name']} {j['kernel']}: depth differs from mono; not timing it")
    return best_per_thread_count(timed, "kernel")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--manifest", required=True)
    p.add_argument("--only", default="", help="comma-separated scene names (default: all)")
    p.add_argument("--pairs", type=int, default=3)
    p.add_argument("--threads", type=thread_counts, default=[1, 2])
    p.add_argument("--embree-dir", default="/tmp/embree-bench")
    p.add_argument("--bench", default="target/release/examples/bench")
    p.add_argument("--modes", default="single,packet4,packet8,packet16,stream")
    p.add_argument(
        "--quality",
        choices=sorted(QUADRAY_PRESET),
        default="medium",
        help="build quality of both tracers (high: Embree's high against quadray's quality)",
    )
    args = p.parse_args()
    if args.pairs < 1:
        p.error("--pairs must be at least 1")
    for path in (os.path.join(args.embree_dir, "run.sh"), args.bench):
        if not os.access(path, os.X_OK):
            p.error(f"{path} is not an executable (build it first)")
    with open(args.manifest) as f:
        scenes = json.load(f)
    wanted = [s for s in args.only.split(",") if s]
    unknown = set(wanted) - {s["name"] for s in scenes}
    if unknown:
        p.error(f"no such scene in the manifest: {', '.join(sorted(unknown))}")
    with tempfile.TemporaryDirectory() as scratch:
        for scene in scenes:
            if wanted and scene["name"] not in wanted:
                continue
            ratios = {}
            for i in range(args.pairs):
                # Swapped every pair: E Q, Q E, E Q, ...
                order = ("embree", "quadray") if i % 2 == 0 else ("quadray", "embree")
                got = {}
                for who in order:
                    print(f"{scene['name']} pair {i + 1}: {who}", file=sys.stderr)
                    if who == "embree":
                        out_dir = os.path.join(scratch, scene["name"])
                        got[who] = run_embree(args, scene, out_dir)
                    else:
                        got[who] = run_quadray(args, scene)
                for t in args.threads:
                    line = {
                        "scene": scene["name"],
                        "threads": t,
                        "pair": i + 1,
                        "first": order[0],
                        "quality": args.quality,
                    }
                    for f in ("primary_mrays", "shadow_mrays"):
                        q, e = got["quadray"][(t, f)], got["embree"][(t, f)]
                        kind = f.split("_")[0]
                        line[f"quadray_{kind}"] = {"mrays": q[0], "kernel": q[1]}
                        line[f"embree_{kind}"] = {"mrays": e[0], "mode": e[1]}
                        line[f"ratio_{kind}"] = round(q[0] / e[0], 3)
                        ratios.setdefault((t, kind), []).append(q[0] / e[0])
                    print(json.dumps(line), flush=True)
            for t in args.threads:
                summary = {
                    "scene": scene["name"],
                    "threads": t,
                    "pairs": args.pairs,
                    "quality": args.quality,
                }
                for kind in ("primary", "shadow"):
                    r = ratios[(t, kind)]
                    summary[f"{kind}_median"] = round(statistics.median(r), 3)
                    summary[f"{kind}_range"] = [round(min(r), 3), round(max(r), 3)]
                print(json.dumps(summary), flush=True)


if __name__ == "__main__":
    main()
