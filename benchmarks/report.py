"""docs/results.md and the README's headline table, made from the committed results JSON.

Every figure in those two places comes from a file under ``benchmarks/results`` or
``experiments/results`` (each made by the command the section names), so a document cannot
disagree with what was measured.

    python benchmarks/report.py            # rewrite docs/results.md and the README's headline table
    python benchmarks/report.py --check    # exit 1 (and say where) when either differs from what the JSON makes

Both also warn of every result older than the last change to the code it measures (`stale_results`).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


ROOT = Path(__file__).resolve().parent.parent
BENCH, EXPER = ROOT / "benchmarks" / "results", ROOT / "experiments" / "results"
RESULTS_MD, README = ROOT / "docs" / "results.md", ROOT / "README.md"
BEGIN, END = "<!-- headline: made by benchmarks/report.py -->", "<!-- end of headline -->"

MACHINE = ("Every figure was measured on one machine: 2 CPU cores (x86-64), 24 GiB of memory, no GPU, "
           "Python 3.11, JAX's CPU build, float32. Its speed drifts by up to a fifth within an hour, so the "
           "benchmarks time the fast path and its baseline in turn in one process and report medians and ratios.")
SOURCES = {"simulated": "simulated detector", "pointrcnn": "PointRCNN"}
CLASSES = ("car", "pedestrian")
MODES = {"nofill": "no fill", "full": "full (the default)", "online": "online"}


def load(folder: Path, name: str) -> dict:
    path = folder / f"{name}.json"
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        sys.exit(f"{path}: missing (run the command its section of docs/results.md names)")


def f2(v) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    return f"{v:.2f}" if isinstance(v, float) else str(v)


def yes(v: bool) -> str:
    return "yes" if v else "no"


def table(header: list[str], rows: list[list]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return out + ["| " + " | ".join(f2(v) for v in r) + " |" for r in rows]


def peer_name(key: str) -> str:
    return key.removesuffix("Tracker")


def best_peer(peers: dict, cls: str, source: str) -> tuple[str, dict]:
    """The peer with the best held-out HOTA (its setting chosen on the other folds)."""
    rows = {k: v["tuned_held_out"] for k, v in peers[source][cls].items() if "tuned_held_out" in v}
    name = max(rows, key=lambda k: rows[k]["HOTA"])
    return name, rows[name]


# ---------------------------------------------------------------- headline (README)

def as_shipped(tune: dict, source: str, cls: str) -> tuple[dict, dict, bool]:
    """The held-out default and online rows of the policy as it ships (`tune.py`'s ``as_shipped``), and
    whether it ships without fills (recovery did not pay on every fold: its modes are those without them)."""
    rows = tune[source]["as_shipped"][cls]
    return rows["default"], rows["online"], not tune[source]["shipped_modes"][cls]["fills"]


def headline() -> list[str]:
    tune, peers, boxes = load(EXPER, "tune"), load(EXPER, "peers"), load(EXPER, "box_only")
    rows = []
    for source in SOURCES:
        for cls in CLASSES:
            if cls not in peers.get(source, {}) or cls not in tune.get(source, {}).get("held_out", {}):
                continue
            name, peer = best_peer(peers, cls, source)
            full, online, unfilled = as_shipped(tune, source, cls)
            rows.append([f"{SOURCES[source]}, {cls}s (masks{', shipped without fills' if unfilled else ''})",
                         f"{full['HOTA']:.1f} / {full['sMOTSA']:.1f}",
                         f"{online['HOTA']:.1f} / {online['sMOTSA']:.1f}",
                         f"{peer['HOTA']:.1f} / {peer['sMOTSA']:.1f} ({peer_name(name)})"])
    for cls in CLASSES:
        full, online = (boxes["held_out"][cls][m] for m in ("full", "online"))
        best = boxes["peers"][cls]["best"]
        peer = boxes["peers"][cls]["pooled"][best]
        rows.append([f"PointRCNN, {cls}s (3D boxes alone; box HOTA / MOTA)", f"{full['HOTA']:.1f} / {full['MOTA']:.1f}",
                     f"{online['HOTA']:.1f} / {online['MOTA']:.1f}", f"{peer['HOTA']:.1f} / {peer['MOTA']:.1f} ({best})"])
    return [BEGIN, *table(["KITTI training sequences, held out", "this project, full: HOTA / sMOTSA",
                           "online", "best peer, held out"], rows), END]


# ---------------------------------------------------------------- docs/results.md

def section_peers() -> list[str]:
    tune, peers = load(EXPER, "tune"), load(EXPER, "peers")
    out = ["## Against the peers, held out (MOTS)", "",
           "The KITTI replay of the twelve training sequences (stereo depth; masks from the simulated detector, "
           "or the visible parts of PointRCNN's 3D boxes); every tracker sees the same detections and is scored "
           "by TrackEval. Held out: the peers' setting and this project's output policy are chosen on three "
           "folds and scored on the fourth (four folds of three sequences). Peers: the `trackers` package "
           "(SORT, ByteTrack, OC-SORT, BoT-SORT, C-BIoU, McByte) and, on PointRCNN, AB3DMOT on the 3D boxes "
           "(its masks the same detections' masks). IDS is TrackEval's CLEAR count.",
           "", f"Commands: `{tune['command']}`, then `{peers['command']}`. Every setting, the defaults and the "
           "gaps bridged: [experiments/results/peers.md](../experiments/results/peers.md); the policies "
           "chosen: [experiments/results/tune.md](../experiments/results/tune.md).", ""]
    cols = ("HOTA", "AssA", "sMOTSA", "MOTSA", "IDS", "FP", "FN")
    rows = []
    for source in SOURCES:
        for cls in CLASSES:
            if cls not in peers.get(source, {}) or cls not in tune[source]["held_out"]:
                continue
            for key, v in peers[source][cls].items():
                if "tuned_held_out" in v:
                    rows.append([SOURCES[source], cls, peer_name(key)] + [v["tuned_held_out"][c] for c in cols])
            for mode, label in MODES.items():
                m = tune[source]["held_out"][cls][mode]
                rows.append([SOURCES[source], cls, f"**this project, {label}**"] + [m[c] for c in cols])
    out += table(["detections", "class", "tracker", *cols], rows)
    per_seq = [(source, cls, peers[source][cls]["per_sequence"]) for source in SOURCES for cls in CLASSES
               if "per_sequence" in peers.get(source, {}).get(cls, {})]
    if per_seq:
        out += ["", "### Per sequence", "",
                "The default and the online mode as they ship against the peer with the best held-out HOTA, each "
                "sequence scored under the setting chosen without it. A sequence with fewer than 100 ground-truth "
                "masks of the class says little (a HOTA of 0 there is often no object of the class at all).", ""]
        rows = []
        for source, cls, seqs in per_seq:
            for s, v in seqs.items():
                peer = next(k for k in v if k not in ("project", "online", "ground_truth"))
                online = v["online"]["HOTA"]
                rows.append([SOURCES[source], cls, s, v["ground_truth"], v["project"]["HOTA"], online, peer_name(peer),
                             v[peer]["HOTA"], v["project"]["HOTA"] - v[peer]["HOTA"], online - v[peer]["HOTA"]])
        out += table(["detections", "class", "sequence", "ground-truth masks", "HOTA", "online HOTA", "peer", "peer HOTA",
                      "difference", "online difference"], rows)
        collapses = peers.get("collapses", [])
        out += ["", f"Collapses (at least 100 ground-truth masks, either mode more than 5 HOTA below the peer): {len(collapses)}"
                + "".join(f"; {c['source']} {c['class']} {c['sequence']} {c['mode']}" for c in collapses) + "."]
    return out


def section_boxes() -> list[str]:
    b = load(EXPER, "box_only")
    out = ["## Tracking from 3D boxes alone", "",
           "PointRCNN's boxes on the twelve KITTI training sequences, with no images, masks, flow or depth, scored "
           "against KITTI's labels by TrackEval's Kitti2DBox; the output policy held out as above. AB3DMOT runs "
           "its own code (`pure-ab-3d-mot`) on the same files, in four variants (with and without ego-motion "
           "correction, with and without its score filter); its best is shown.", "",
           f"Command: `{b['command']}` ([experiments/results/box_only.md](../experiments/results/box_only.md), "
           "with every variant and sequence).", ""]
    cols = ("HOTA", "AssA", "MOTA", "IDS*", "FP", "FN")
    rows = []
    for cls in CLASSES:
        for name, m in b["peers"][cls]["pooled"].items():
            rows.append([cls, name] + [m[c] for c in cols])
        for mode, label in MODES.items():
            rows.append([cls, f"**this project, {label}**"] + [b["held_out"][cls][mode][c] for c in cols])
    out += table(["class", "tracker", *cols], rows)
    if "held_out_3d" in b:
        best = {cls: b["peers"][cls]["best"] for cls in CLASSES}
        out += ["", "The same results with the 3D MOT metrics 3D-MOT papers report (AB3DMOT's evaluation, "
                "`eval --boxes --3d`; sAMOTA, AMOTA and AMOTP averaged over recall, MOTA at the best threshold; AB3DMOT's "
                "variant with the best HOTA, all four in experiments/results/box_only.md):", ""]
        cols3 = ("sAMOTA", "AMOTA", "AMOTP", "MOTA", "IDS", "FP", "FN")
        rows = []
        for cls in CLASSES:
            for iou in b["peers_3d"][cls][best[cls]]:
                rows.append([cls, iou, best[cls]] + [b["peers_3d"][cls][best[cls]][iou][c] for c in cols3])
                for mode, label in MODES.items():
                    rows.append([cls, iou, f"**this project, {label}**"] + [b["held_out_3d"][cls][mode][iou][c] for c in cols3])
        out += table(["class", "3D IoU", "tracker", *cols3], rows)
        check = EXPER / "ab3dmot_eval_check.json"
        if check.is_file():
            c = json.loads(check.read_text())
            out += ["", f"These figures agree with AB3DMOT's own evaluation script run on the same files to "
                    f"{c['largest_difference']['fractions']:.5f} (fractions, printed by it to 4 decimals) and "
                    f"{c['largest_difference']['counts']} in the counts, over {', '.join(c['results'])} "
                    f"(`{c['made']['command']}`, [experiments/results/ab3dmot_eval_check.json]"
                    "(../experiments/results/ab3dmot_eval_check.json))."]
    collapses = b.get("collapses", [])
    out += ["", f"Collapses per sequence (more than 5 HOTA below the best AB3DMOT variant, at least 100 "
                f"ground-truth boxes): {len(collapses)}."]
    pc3t_path = EXPER / "pc3t.json"
    if pc3t_path.is_file():
        p = json.loads(pc3t_path.read_text())
        out += ["", "PC3T (the strongest open tracker for these boxes, run from its checkout) on the same files, in its "
                "three modes, its two score thresholds chosen on the folds like this project's settings, against this "
                f"project's held-out rows above (`{p['made']['command']}`, [experiments/results/pc3t.md]"
                "(../experiments/results/pc3t.md), with its shipped settings, the 3D metrics and every sequence):", ""]
        cols3 = ("HOTA", "AssA", "MOTA", "IDS*", "FP", "FN")
        rows = []
        for cls in CLASSES:
            for mode, m in p["held_out"][cls].items():
                rows.append([cls, f"PC3T {mode.replace('_', '-')}, held out"] + [m[c] for c in cols3])
            for mode, label in MODES.items():
                rows.append([cls, f"**this project, {label}**"] + [b["held_out"][cls][mode][c] for c in cols3])
        out += table(["class", "tracker", *cols3], rows)
        below = p.get("below", [])
        out += ["", f"Sequences with at least 100 ground-truth boxes where the default mode is more than 3 HOTA below "
                f"PC3T's best mode: {len(below)}" + "".join(f"; {x['class']} {x['sequence']}" for x in below) + "."]
    s = load(BENCH, "box_speed")
    out += ["", "As a user runs it, from disk, all twelve sequences in one `motsfusion-jax track` process "
            f"(`{s['command']}`): {s['track_cold_ms_per_frame']:.2f} ms/frame cold (empty compilation cache), "
            f"{s['track_warm_median_ms_per_frame']:.2f} warm (median of {len(s['track_warm_ms_per_frame'])}), "
            f"against AB3DMOT's {s['ab3dmot_median_ms_per_frame']:.2f} on the same files "
            f"(ratio {s['warm_over_ab3dmot_median']:.3f}); the result files of every run identical: "
            f"{yes(s['identical_result_files'])}."]
    if "pc3t_median_ms_per_frame" in s:
        out += ["", f"CPU time of each whole process (user + system, all its threads) per frame: this project "
                f"{s['track_cpu_ms_per_frame']:.2f} ms, AB3DMOT {s['ab3dmot_cpu_ms_per_frame']:.2f}, PC3T (global mode) "
                f"{s['pc3t_cpu_ms_per_frame']:.2f} (wall {s['pc3t_median_ms_per_frame']:.2f}); this project over PC3T: "
                f"{s['warm_over_pc3t_cpu_median']:.3f} in CPU time, {s['warm_over_pc3t_median']:.3f} in wall time."]
    return out


def section_ablation() -> list[str]:
    m = load(EXPER, "method_ablation")
    out = ["## The paper's ablation (Table I) on the KITTI replay", "",
           "Every track reported (no output policy), as in the paper; 2D tracklets, then 3D merging, then "
           "recovery, the online variant and oracle association.", "",
           f"Command: `{m['command']}` ([experiments/results/method_ablation.md](../experiments/results/method_ablation.md)).", ""]
    names = {"2d": "2D tracklets", "nofill": "+ 3D merging (no fill)", "full": "+ recovery (full)",
             "online": "online", "oracle": "oracle association"}
    rows = []
    for source in SOURCES:
        if source not in m:
            continue
        for cls in CLASSES:
            for variant, label in names.items():
                r = m[source].get(variant, {}).get("per_class", {}).get(cls)
                if r and r["TP"] + r["FN"] > 0:
                    rows.append([SOURCES[source], cls, label, r["sMOTSA"], r["HOTA"], r["IDS"], r["FP"], r["FN"]])
    return out + table(["detections", "class", "variant", "sMOTSA", "HOTA", "IDS", "FP", "FN"], rows)


def section_speed() -> list[str]:
    fit, pipe = load(BENCH, "fit_speed"), load(BENCH, "pipeline_speed")
    out = ["## Speed", "", "### Fitting every frame pair's motion", "",
           f"`python benchmarks/fit_speed.py`: realistic pairs ({fit['pairs']} for `fit_se2`, up to "
           f"{fit['points_per_pair_max']} points each, 10 % gross outliers), each objective against "
           f"`scipy.optimize.minimize` per pair on the same objective ({fit['baseline_pairs']} pairs; for the plain "
           f"fit that is the released code), median of {fit['repeats']} runs"
           + (f"; the speed-up is the median of {fit['rounds']} alternating rounds' ratios (their range in brackets: the "
              f"baseline's own time varies between runs)." if "rounds" in fit else "."), ""]
    work = {"plain": "closed-form weighted Procrustes, one pass for the moments", "whitened": "optimistix Gauss-Newton under `vmap`",
            "huber": "reweighted closed form in a `lax` loop", "whitened+huber": "reweighted Gauss-Newton"}
    span = lambda o: f"{o['speedup']:.0f}" + (f" ({o['speedup_range'][0]:.0f}-{o['speedup_range'][1]:.0f})" if "speedup_range" in o else "")
    rows = [[name, work.get(name, ""), f"{o['baseline_us_per_pair']:.0f}", o["us_per_pair"], span(o),
             f"{o['converged_fraction']:.3f}", f"{o['baseline_median_trans_err_m']:.4f}", f"{o['median_trans_err_m_subset']:.4f}"]
            for name, o in fit["objectives"].items()]
    out += table(["objective", "what does the work", "scipy µs/pair", "fit_se2 µs/pair", "speed-up", "converged",
                  "centre error (m), scipy", "ours"], rows)
    if fit.get("sweep"):
        sweep = fit["sweep"]
        objectives = list(dict.fromkeys(r["objective"] for r in sweep))
        sizes = list(dict.fromkeys((r["pairs"], r["points"]) for r in sweep))
        cell = {(r["pairs"], r["points"], r["objective"]): r for r in sweep}
        out += ["", "Against reading the inputs once (the same command): each fit's time over a jitted sum of the arrays "
                "it reads (points, mask, and the information matrices for the whitened fits), same process, alternating "
                "rounds, median of the rounds' ratios; µs per pair of the fit in brackets.", ""]
        out += table(["pairs", "points", "read once µs/pair", *objectives],
                     [[f"{pairs}", f"{points}", f"{cell[(pairs, points, objectives[0])]['bound_us_per_pair']:.3f}",
                       *(f"{cell[(pairs, points, o)]['over_bound']:.1f}x ({cell[(pairs, points, o)]['us_per_pair']:.2f})"
                         for o in objectives)] for pairs, points in sizes])
        if fit.get("padding"):
            pad = fit["padding"]
            out += ["", f"A batch between buckets is padded first (a copy of its arrays): 5000 pairs of 200 points, padded to "
                    f"5120, took {pad['ms_5000_pairs_padded']:.1f} ms, 5120 pairs {pad['ms_5120_pairs']:.1f} ms "
                    f"({pad['ratio']:.2f}x). NumPy inputs are padded on the host as they are transferred."]
    out += ["", "### The stages, inputs in memory", "",
            f"`{pipe['command']}`: {pipe['source']}, {pipe['detections_per_frame']:.1f} detections per frame, "
            f"median of {pipe['repeats']}; the baseline is the same tracker with the released code's per-pair scipy fit.", ""]
    stages = list(pipe["ms_per_frame"])
    out += table(["ms per frame", *stages],
                 [["JAX core", *(pipe["ms_per_frame"][k] for k in stages)],
                  ["scipy per pair", *(pipe["scipy_baseline_ms_per_frame"][k] for k in stages)]])
    out += ["", f"Fusion {pipe['speedup_fusion']:.1f}x faster; {pipe['difference']['identical_records_fraction']:.3f} "
            f"of the records identical, links {pipe['difference']['common_links']} of {pipe['difference']['links'][0]} in common."]
    if "fit_ms_per_frame" in pipe:
        out[-1] += (f" The batched pair fit itself (inside fusion) took {pipe['fit_ms_per_frame']:.2f} ms per frame, "
                    f"{100 * pipe['fit_share_of_stages_1_to_5']:.1f} % of stages 1-5.")
    against = BENCH / "pipeline_speed_against.json"
    if against.is_file():
        ag = json.loads(against.read_text())
        share, fit_ms = ag["fit_share_of_stages_1_to_5"], ag["fit_ms_per_frame"]
        out[-1] += (f" Against the tracker of an earlier version (`{ag['command']}`, a checkout of it, runs alternating in one "
                    f"process): its pair fit {fit_ms['against']:.2f} ms per frame ({100 * share['against']:.1f} % of stages 1-5), "
                    f"this one's {fit_ms['this']:.2f} ({100 * share['this']:.1f} %); stages 1-5 "
                    f"{ag['stages_1_to_5_ms_per_frame']['against']:.1f} against {ag['stages_1_to_5_ms_per_frame']['this']:.1f} ms per frame.")
    e2e = load(BENCH, "e2e_speed")
    ms = e2e["ms_per_frame"]
    out += ["", "### What a user waits for: `track` from disk", "",
            f"`{e2e['command']}`: sequence {e2e['sequence']} ({e2e['frames']} frames).", ""]
    out += table(["ms per frame", "value"], [["decoding the inputs, one thread", ms["decode_one_thread"]],
                                             ["decoding, two threads", ms["decode_two_threads"]],
                                             ["track, first process", ms["track_first"]],
                                             ["track, warm (median)", ms["track_warm"]],
                                             ["the stages alone, inputs in memory", ms["stages_in_memory"]]])
    read = load(BENCH, "read_speed")
    out += ["", f"Reading ahead in a thread pool while tracking (`{read['command']}`): "
            f"{read['ms_per_frame']['ahead']['wall']:.1f} against {read['ms_per_frame']['in turn']['wall']:.1f} ms/frame "
            f"in turn ({read['speed_up_wall']:.2f}x), results identical: {yes(read['identical_results'])}."]
    stream = BENCH / "stream_speed.json"
    if stream.is_file():
        st = json.loads(stream.read_text())
        out += ["", f"The streaming API (`{st['command']}`; the online mode and the stream are one implementation, the stream adds "
                f"the checking and copying of each frame's arrays): `OnlineTracker.step` frame by frame against "
                f"`track_sequence(..., \"online\")` on the same frames held in memory, {st['stream_median']:.1f} against "
                f"{st['online_median']:.1f} ms/frame (median of the per-round ratios {st['stream_over_online_median']:.2f}), and against "
                f"the online mode reading the sequence folder as `track --mode online` does, {st['online_disk_median']:.1f} ms/frame "
                f"(ratio {st['stream_over_online_disk_median']:.2f}); records identical: {yes(st['identical_records'])}."]
        if "step_ms" in st:
            out[-1] += (f" A step (one frame in, the decided records out) took {st['step_ms']['median']:.1f} ms (median; 90 % under "
                        f"{st['step_ms']['p90']:.1f}, the slowest {st['step_ms']['max']:.1f}: a frame that ends long tracklets filters and "
                        f"fits their pairs), and a frame's records come {st['delay_frames']} frames after it (the output policy's delay).")
        if "against_version" in st:
            ratios = st["stream_over_against_online"]
            out[-1] += (f" Against the online mode of {st['against_version']} (a checkout of its commit), which fused a whole sequence "
                        f"in one batch before it merged frame by frame: {st['against_online_median']:.1f} ms/frame, the stream "
                        f"{st['stream_over_against_online_median']:.2f} times it (median of the per-round ratios, range "
                        f"{min(ratios):.2f} to {max(ratios):.2f}).")
        if "against_stream_median" in st:
            ratios = st["stream_over_against_stream"]
            out[-1] += (f" Its stream, which kept a second implementation of the online mode: {st['against_stream_median']:.1f} "
                        f"ms/frame, this stream {st['stream_over_against_stream_median']:.2f} times it (range {min(ratios):.2f} to "
                        f"{max(ratios):.2f}). The difference to that online mode is stage 2's outlier filter (LOF): a stream filters "
                        f"the pairs of the tracklets that ended at each frame, a few sets at a time, where a whole-sequence batch "
                        f"filters them 64 at a time on a worker thread while it gathers the next.")
    lof = load(BENCH, "lof_speed")
    out += ["", f"LOF outlier removal (`python benchmarks/lof_speed.py`): {lof['top_k_ms_per_chunk']:.1f} ms per chunk of "
            f"{lof['sets_per_chunk']} point sets in the JAX top-k against {lof['host_ms_per_chunk']:.1f} on the host "
            f"({lof['host_threads']} threads), masks identical: {yes(lof['identical_masks'])}; `auto` (the default) takes the host path on a CPU."]
    sc = load(BENCH, "scaling")
    runs = sc["runs"]
    out += ["", "### Batches", "",
            f"`python benchmarks/scaling.py`: {sc['sequences']} sequences, {sc['frames']} frames, {sc['cpu_cores']} cores.", ""]
    out += table(["run", "wall (s)", "peak memory (GB)", "files identical to one worker"],
                 [[k, v["wall_s"], v["peak_rss_gb"], v.get("identical_files", "-")] for k, v in runs.items()])
    rs, sr = load(BENCH, "render_speed"), load(BENCH, "sensor_report")
    out += ["", "### Scene generator", "",
            f"One {rs['image_size'][1]} x {rs['image_size'][0]} frame with {rs['objects']} objects (depth, instance map, "
            f"both flows): {1e3 * rs['frame_total_s']:.0f} ms (`{rs['command']}`). Depth models on the street "
            f"(`{sr['command']}`), end-point error:"]
    street = sr["synth (seed 0)"]["depth"]
    out += [""] + table(["depth", *street], [["EPE (m)", *(v.get("epe_m", "-") for v in street.values())]])
    dc = load(BENCH, "device_check")
    out += ["", "### On an accelerator", "",
            f"`{dc['command']}` on backend `{dc['backend']}` (JAX {dc['jax_version']}): tracker "
            f"{dc['tracker']['total_ms_per_frame']:.1f} ms/frame on {dc['tracker']['source']}; the fit "
            f"{dc['fit']['100000']['plain_us_per_pair']:.2f} µs/pair plain, {dc['fit']['100000']['whitened_us_per_pair']:.1f} "
            "whitened, on 100000 pairs." + (" No accelerator has been available to run it on; these are the CPU's figures."
                                            if dc["backend"] == "cpu" else "")]
    return out


def section_more() -> list[str]:
    return ["## The other tables", "",
            "Each made by its script in `experiments/` (`--update-results` rewrites it); "
            "[experiments/README.md](../experiments/README.md) says what each measures.", ""] + [
        f"- [{p.stem}](../experiments/results/{p.name})" for p in sorted(EXPER.glob("*.md"))]


def results_md() -> str:
    parts = [["# Results", "",
              "Made by `python benchmarks/report.py` from `benchmarks/results/*.json` and "
              "`experiments/results/*.json`; edit those (by rerunning their commands), not this file.", "", MACHINE, "",
              "A results JSON written by a benchmark or experiment records what made it under `made`: the git checkout, "
              "the package versions and the command, with `$MOTSFUSION_KITTI_ROOT` for the data folder. "
              "`python benchmarks/report.py` (and its `--check`) also lists every committed result older than the last "
              "commit to the code it measures (the modules its script imports): those figures were measured on older code."]]
    parts += [section_peers(), section_boxes(), section_ablation(), section_speed(), section_more()]
    return "\n\n".join("\n".join(p) for p in parts) + "\n"


def readme_with_headline(text: str) -> str:
    if BEGIN not in text or END not in text:
        sys.exit(f"{README}: no headline block ({BEGIN} ... {END})")
    head, rest = text.split(BEGIN, 1)
    return head + "\n".join(headline()) + rest.split(END, 1)[1]


def _shown(path: Path) -> str:
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


#: what writes a result rather than being measured by it: the helpers and modules `measured_code` leaves out
WRITERS = ("outputs", "src/motsfusion_jax/host/textfile.py", "src/motsfusion_jax/tracking/provenance.py")


def measured_code(script: Path, seen: set | None = None) -> set[Path]:
    """The package's modules and packages ``script`` imports (``motsfusion_jax.a.b`` as ``src/motsfusion_jax/a/b.py``
    or its folder), with those of the helper scripts beside it that it imports (``common``, ``outputs``, ...)."""
    import ast

    seen = set() if seen is None else seen
    if script in seen or not script.is_file():
        return set()
    seen.add(script)
    found: set[Path] = set()
    for node in ast.walk(ast.parse(script.read_text())):
        names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
            [node.module] if isinstance(node, ast.ImportFrom) and node.module and not node.level else []
        for name in names:
            parts = name.split(".")
            if parts[0] == "motsfusion_jax":
                base = ROOT / "src" / Path(*parts)
                found.add(base if base.is_dir() else base.with_suffix(".py"))
            elif len(parts) == 1 and name not in WRITERS:  # a helper script beside it
                found |= measured_code(script.parent / f"{name}.py", seen)
    return {path for path in found if path.exists() and path.relative_to(ROOT).as_posix() not in WRITERS}


def _git(*args: str) -> str | None:
    import subprocess

    try:
        done = subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def stale_results() -> list[str]:
    """One line per committed result whose code changed in a commit after the one that wrote it: the code a
    result measures being the modules its script imports (`measured_code`)."""
    if _git("rev-parse", "--git-dir") is None:
        return []
    lines = []
    for folder in (BENCH, EXPER):
        for result in sorted(folder.glob("*.json")):
            stem = result.stem
            script = folder.parent / f"{stem}.py"
            while not script.is_file() and "_" in stem:  # tune_depth.json is tune.py's
                stem = stem.rsplit("_", 1)[0]
                script = folder.parent / f"{stem}.py"
            made = _git("log", "-1", "--format=%H", "--", str(result))
            code = sorted(measured_code(script)) + [script]
            if not made or not script.is_file():
                continue
            since = _git("rev-list", "--count", f"{made}..HEAD", "--", *map(str, code))
            if since and int(since) > 0:
                lines.append(f"  {_shown(result)}: {since} commit(s) since, to {len(code)} file(s) or package(s) it measures")
    return ([f"stale: {len(lines)} committed result(s) older than the code they measure (the modules their script "
             f"imports); rerun each with the command its section of docs/results.md names:"] + lines) if lines else []


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--check", action="store_true", help="change nothing; exit 1 when a document is not what the JSON makes")
    args = p.parse_args(argv)
    wanted = {RESULTS_MD: results_md(), README: readme_with_headline(README.read_text())}
    stale = [path for path, text in wanted.items() if not path.is_file() or path.read_text() != text]
    for line in stale_results():  # a warning: the figures still say what was measured, only not on today's code
        print(line, file=sys.stderr)
    if args.check:
        for path in stale:
            print(f"{_shown(path)}: differs from what the results JSON makes; run python benchmarks/report.py")
        return 1 if stale else 0
    for path in stale:
        path.write_text(wanted[path])
        print(f"wrote {_shown(path)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
