#!/usr/bin/env python3
"""Undique against Mitsuba 3 on one fog-and-wall scene, one thread each
(issue #17, part 3): CPU seconds to a 5 % median per-pixel error.

In one run, on one thread each, both renderers render the scene
(tools/peer/fog_wall.toml, and its Mitsuba twin from tools/peer/mitsuba_fog.py)
R times with different seeds at a few sample counts:

* Undique as a subprocess, `undique render SCENE --threads 1 --quiet`, its
  CPU time (user + system) from getrusage(RUSAGE_CHILDREN) around it; its
  image is cube.npy summed over time (one bin, the whole window: ungated);
* Mitsuba 3 in this process (variant scalar_rgb, volpath, max_depth = -1),
  after drjit.set_thread_count(1), its CPU time from time.process_time()
  around mi.load_dict + mi.render, with each of the samplers asked for.

The per-pixel error of one render is measured from the R replicas (no
reference image), over the lit pixels: those at least LIT_FRACTION of the
95th percentile of the best Mitsuba image (the beam's footprint on the wall;
the halo outside it is an order of magnitude dimmer). Two figures:

* median: the median over the lit pixels of each pixel's relative standard
  deviation across the replicas (sample standard deviation / mean): the
  issue's "median per-pixel error", literally. Both renderers' pixels are
  heavy-tailed in this scene (a few renders of a pixel carry one score that
  is 0.5 to 2 times the pixel's whole value), and with R replicas this
  figure mostly sees the pixels that caught no such score: it is blind to
  them, and it depends on R;
* ring: the same median after the relative variance is pooled over each
  ring of one pixel width about the beam axis (the scene is radially
  symmetric, so a ring's pixels share one variance; 4 to 92 lit pixels x R
  replicas estimate it with the rare heavy scores included).

CPU time to 5 % is given two ways: the issue's fit error = k / sqrt(CPU s)
to all the points of a setting (in logs, slope fixed at -1/2), and the
power law through the two points that bracket 5 % (or the two largest
counts, an extrapolation). Neither renderer is on the 1/sqrt law at these
counts, so the two differ; the local slope is printed.

Before any ratio is printed the two images are checked to agree: Undique's
energies are turned into radiance with the pupil area and pixel solid angle
(mitsuba_fog.undique_units), and the two mean images are compared pixel by
pixel and as a radial profile, after scaling by one common factor (printed:
it is the absolute calibration, 1 when the units match), with the standard
errors of both means (the per-pixel variance smoothed over 3 x 3 pixels so
that R replicas still give a steady sigma): chi^2/dof and the largest
deviation in sigmas.

Direct mode (`--mode direct`, analog: a photon counts only when it crosses
the pupil) is run too. With a 2 mm pupil at 20-100 m it captures about 1e-11
of the photons, so it gets no pixel at all in any run this script can
afford; its CPU time to 5 % is then estimated from Poisson statistics
(relative error 1/sqrt(hits), hits = photons x pixel energy / launched
energy, the pixel energy taken from the semi-analytic image) and its
measured photon rate. That figure is labelled as an estimate.

Usage (from the repository root, after `cargo build --release` and
`pip install mitsuba`):

    python3 tools/peer/compare.py [--replicas 5] [--spp 256,1024] [--json out.json]
"""

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import mitsuba_fog as mf  # noqa: E402

TARGET = 0.05
LIT_FRACTION = 0.5


def thread_cpu_ticks():
    """CPU ticks (user + system) of each thread of this process."""
    out = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            out[tid] = int(fields[11]) + int(fields[12])
        except (OSError, IndexError):
            pass
    return out


def children_cpu():
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_undique(binary, scene, photons, seed, mode, workdir):
    out = os.path.join(workdir, f"u_{mode}_{photons}_{seed}")
    cmd = [binary, "render", scene, "--photons", str(photons), "--seed", str(seed), "--threads", "1", "--quiet", "--out", out]
    if mode != "semi-analytic":
        cmd += ["--mode", mode]
    c0, w0 = children_cpu(), time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    cpu, wall = children_cpu() - c0, time.perf_counter() - w0
    img = np.load(os.path.join(out, "cube.npy"))[..., 0].astype(np.float64).sum(axis=0)
    with open(os.path.join(out, "summary.json")) as f:
        summ = json.load(f)
    return img, cpu, wall, summ


def run_mitsuba(scene, params, sampler, spp, seed):
    """Image, CPU s, wall s and the sample count the sampler really took
    (orthogonal and multijitter round it)."""
    mi = mf._mi()
    c0, w0 = time.process_time(), time.perf_counter()
    sc = mi.load_dict(mf.build(scene, sampler, spp, params))
    img = np.array(mi.render(sc, seed=int(seed)), dtype=np.float64)[..., 0]
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    return img, cpu, wall, int(sc.sensors()[0].sampler().sample_count())


def ring_index(n):
    """Ring of one pixel width about the image centre, for each pixel."""
    c = np.arange(n) + 0.5 - 0.5 * n
    return np.floor(np.hypot(*np.meshgrid(c, c))).astype(int)


def pixel_errors(imgs, lit):
    """Per-pixel relative errors of one render, from R replicas, over the
    lit pixels:
    median: the median of each pixel's replica RSD (sample standard
      deviation / mean): the issue's "median per-pixel error", literally;
    ring:   the median of sqrt(relative variance pooled over the pixel's
      ring about the beam axis): the scene is radially symmetric, so a ring
      of 4 to 92 lit pixels x R replicas estimates the variance that the
      pixels of that ring share, rare heavy scores included;
    rms:    the root mean square of the replica RSDs."""
    a = np.array(imgs)
    mean = a.mean(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(mean > 0, a.var(axis=0, ddof=1) / mean**2, np.inf)
    ring = ring_index(a.shape[1])
    pooled = np.empty_like(rel)
    for k in np.unique(ring):
        m = ring == k
        pooled[m] = rel[m].mean()
    return {
        "median": float(np.median(np.sqrt(rel[lit]))),
        "ring": float(np.median(np.sqrt(pooled[lit]))),
        "rms": float(np.sqrt(rel[lit].mean())),
    }


def fit(points):
    """points: [(cpu_s, err)], increasing counts. Returns
    sqrt_law: CPU s to TARGET from err = k/sqrt(cpu) fitted to all points
      (in logs, slope fixed at -1/2), as issue #17 says;
    sqrt_law_top: the same law through the largest count alone, the point
      nearest the asymptotic regime where every estimator follows it;
    local: CPU s to TARGET along the power law through the two points that
      bracket TARGET, or the two largest counts when none does;
    slope: the free log-log slope of all points; local_slope: of the two."""
    pts = [(c, e) for c, e in points if e > 0 and math.isfinite(e)]
    nan = float("nan")
    if not pts:
        return {"sqrt_law": nan, "sqrt_law_top": nan, "local": nan, "slope": nan, "local_slope": nan}
    lc = np.log([c for c, _ in pts])
    le = np.log([e for _, e in pts])
    k = float(np.exp(np.mean(le + 0.5 * lc)))
    c_top, e_top = pts[-1]
    out = {
        "sqrt_law": (k / TARGET) ** 2,
        "sqrt_law_top": c_top * (e_top / TARGET) ** 2,
        "slope": float(np.polyfit(lc, le, 1)[0]) if len(pts) > 1 else nan,
    }
    if len(pts) < 2:
        out.update(local=nan, local_slope=nan)
        return out
    i = next((j for j in range(len(pts) - 1) if (le[j] - math.log(TARGET)) * (le[j + 1] - math.log(TARGET)) <= 0), len(pts) - 2)
    sl = (le[i + 1] - le[i]) / (lc[i + 1] - lc[i])
    out["local_slope"] = float(sl)
    out["local"] = float(math.exp(lc[i] + (math.log(TARGET) - le[i]) / sl)) if sl < 0 else float("inf")
    return out


def smoothed_var_of_mean(imgs):
    """Variance of the replica mean per pixel: the per-pixel relative
    variance averaged over the 3 x 3 neighbourhood (edges: what exists), or
    the pixel's own where that is larger."""
    a = np.array(imgs)
    r = a.shape[0]
    mean = a.mean(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(mean > 0, a.var(axis=0, ddof=1) / mean**2, 0.0)
    pad = np.pad(rel, 1, mode="constant", constant_values=np.nan)
    stack = np.array([pad[i : i + rel.shape[0], j : j + rel.shape[1]] for i in range(3) for j in range(3)])
    # A pixel's own variance where it is the larger: a rare heavy score must
    # not be diluted into its neighbours'.
    rel_s = np.maximum(np.nanmean(stack, axis=0), rel)
    return mean, rel_s * mean**2 / r


def agreement(u_imgs, m_imgs, units, lit):
    """Undique (J) against Mitsuba (radiance): common scale, chi^2/dof and
    the largest deviation in sigmas, per pixel (lit and all) and radially."""
    um, uv = smoothed_var_of_mean([i / units for i in u_imgs])
    mm, mv = smoothed_var_of_mean(m_imgs)
    scale = float(um[lit].sum() / mm[lit].sum())
    res = {"absolute_scale_undique_over_mitsuba": scale}
    for name, mask in (("lit_pixels", lit), ("all_pixels", np.ones_like(lit))):
        d = (um - scale * mm)[mask]
        s2 = (uv + scale**2 * mv)[mask]
        z = d / np.sqrt(s2)
        res[name] = {"n": int(mask.sum()), "chi2_per_dof": float((z**2).sum() / (mask.sum() - 1)), "max_abs_sigma": float(np.abs(z).max())}
    # Radial profile: rings of one pixel width about the image centre.
    ring = ring_index(um.shape[0])
    prof = []
    zs = []
    for k in range(ring.max() + 1):
        m = ring == k
        if not m.any():
            continue
        ua = [(i / units)[m].mean() for i in u_imgs]
        ma = [i[m].mean() for i in m_imgs]
        u_mean, m_mean = np.mean(ua), np.mean(ma)
        s = math.sqrt(np.var(ua, ddof=1) / len(ua) + scale**2 * np.var(ma, ddof=1) / len(ma))
        z = (u_mean - scale * m_mean) / s
        zs.append(z)
        prof.append({"radius_px": k + 0.5, "undique": u_mean / scale, "mitsuba": m_mean, "ratio": u_mean / (scale * m_mean), "sigma": z})
    zs = np.array(zs)
    res["radial"] = {"rings": len(zs), "chi2_per_dof": float((zs**2).sum() / (len(zs) - 1)), "max_abs_sigma": float(np.abs(zs).max()), "profile": prof}
    return res


def check_one_thread(scene, params):
    """Renders once with drjit.set_thread_count(1) and reports how many of
    this process's threads took CPU time during the render."""
    import drjit as dr

    dr.set_thread_count(1)
    t0 = thread_cpu_ticks()
    c0, w0 = time.process_time(), time.perf_counter()
    mf.render(mf.build(scene, "independent", 256, params), 12345)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    t1 = thread_cpu_ticks()
    busy = {tid: t1[tid] - t0.get(tid, 0) for tid in t1}
    total = sum(busy.values())
    working = sorted((v for v in busy.values() if v > 0.02 * total), reverse=True)
    return {
        "drjit_thread_count": dr.thread_count(),
        "threads_in_process": len(t1),
        "threads_that_worked": len(working),
        "ticks_of_those_threads": working,
        "cpu_s": cpu,
        "wall_s": wall,
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=os.path.join(HERE, "fog_wall.toml"))
    ap.add_argument("--undique", default=os.path.join(HERE, "..", "..", "target", "release", "undique"))
    ap.add_argument("--replicas", type=int, default=5)
    ap.add_argument("--photons", default="100000,400000,1600000", help="Undique semi-analytic photon counts")
    ap.add_argument("--direct-photons", default="1000000", help="Undique direct-mode photon counts")
    ap.add_argument("--spp", default="256,1024", help="Mitsuba samples per pixel")
    ap.add_argument("--samplers", default=",".join(mf.SAMPLERS))
    ap.add_argument("--json", help="write every figure here")
    ap.add_argument("--keep", help="keep Undique's outputs in this directory")
    a = ap.parse_args()
    photons = [int(float(x)) for x in a.photons.split(",")]
    direct_photons = [int(float(x)) for x in a.direct_photons.split(",")]
    spps = [int(x) for x in a.spp.split(",")]
    samplers = a.samplers.split(",")
    R = a.replicas
    binary = os.path.abspath(a.undique)
    params = mf.scene_params(a.scene)
    units = mf.undique_units(params)
    workdir = a.keep or tempfile.mkdtemp(prefix="undique_peer_")
    os.makedirs(workdir, exist_ok=True)
    report = {"scene": os.path.relpath(a.scene), "replicas": R, "target_error": TARGET, "cpu": os.cpu_count(), "loadavg_start": os.getloadavg()}

    print(f"scene {report['scene']}, {R} replicas per point, one thread each; load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs", flush=True)
    one = check_one_thread(a.scene, params)
    report["mitsuba_one_thread_check"] = one
    print(
        f"Mitsuba one-thread check: drjit thread_count {one['drjit_thread_count']}, {one['threads_that_worked']} of "
        f"{one['threads_in_process']} threads took CPU during a render (ticks {one['ticks_of_those_threads']}), "
        f"CPU {one['cpu_s']:.2f} s in {one['wall_s']:.2f} s wall",
        flush=True,
    )

    t_start = time.perf_counter()
    # Interleaved: each replica round runs every setting once, so a change
    # of the machine's load during the run hits all settings alike.
    settings = [("undique semi-analytic", n) for n in photons] + [("undique direct", n) for n in direct_photons]
    settings += [(f"mitsuba {s}", n) for s in samplers for n in spps]
    data = {key: {"imgs": [], "cpu": [], "wall": [], "mc_wall": [], "interactions": []} for key in settings}
    for r in range(R):
        for name, n in settings:
            d = data[(name, n)]
            # A seed of its own for every render: no two share a stream.
            seed = 1000 + 100 * settings.index((name, n)) + r
            if name.startswith("undique"):
                mode = name.split()[1]
                img, cpu, wall, summ = run_undique(binary, a.scene, n, seed, mode, workdir)
                d["mc_wall"].append(summ["wall_s"])
                d["interactions"].append(summ["interactions"])
                d["summary"] = summ
                assert summ["threads"] == 1, summ["threads"]
            else:
                img, cpu, wall, d["spp_used"] = run_mitsuba(a.scene, params, name.split()[1], n, seed)
            d["imgs"].append(img)
            d["cpu"].append(cpu)
            d["wall"].append(wall)
        print(f"  replica round {r + 1}/{R} done, {time.perf_counter() - t_start:.0f} s", flush=True)

    # Lit pixels: from the best-resolved Mitsuba image (all samplers' largest
    # spp pooled).
    ref = np.mean([np.mean(data[(f"mitsuba {s}", max(spps))]["imgs"], axis=0) for s in samplers], axis=0)
    lit = ref >= LIT_FRACTION * np.percentile(ref, 95)
    report["lit_pixels"] = int(lit.sum())
    print(f"lit pixels: {lit.sum()} of {lit.size} (>= {LIT_FRACTION} x the 95th percentile of the Mitsuba image)")

    # Agreement of the images, before any timing is trusted.
    u_best = data[("undique semi-analytic", max(photons))]["imgs"]
    agree = {}
    for s in samplers:
        agree[s] = agreement(u_best, data[(f"mitsuba {s}", max(spps))]["imgs"], units, lit)
    report["agreement"] = agree
    print(f"\nagreement, Undique semi-analytic {max(photons)} photons against Mitsuba {max(spps)} spp ({R} replicas each):")
    print(f"  {'sampler':12s} {'scale':>8s} {'lit chi2/dof':>12s} {'max|z|':>7s} {'all chi2/dof':>12s} {'max|z|':>7s} {'radial chi2/dof':>15s} {'max|z|':>7s}")
    for s, g in agree.items():
        print(
            f"  {s:12s} {g['absolute_scale_undique_over_mitsuba']:8.4f} {g['lit_pixels']['chi2_per_dof']:12.2f} {g['lit_pixels']['max_abs_sigma']:7.2f} "
            f"{g['all_pixels']['chi2_per_dof']:12.2f} {g['all_pixels']['max_abs_sigma']:7.2f} {g['radial']['chi2_per_dof']:15.2f} {g['radial']['max_abs_sigma']:7.2f}"
        )
    print("  radial profile (independent sampler; ring radius px: Undique/Mitsuba after the common scale, deviation in sigmas):")
    print("   " + "  ".join(f"{p['radius_px']:.1f}:{p['ratio']:.3f}({p['sigma']:+.1f})" for p in agree[samplers[0]]["radial"]["profile"]))

    # Errors and fits.
    results = {}
    names = ["undique semi-analytic"] + [f"mitsuba {s}" for s in samplers]
    print(f"\nper-pixel relative error over the {lit.sum()} lit pixels against CPU s per render ({R} replicas):")
    print("  median = median of the replica RSDs (the issue's figure); ring = median with the variance pooled over rings about the axis; rms")
    for name in names:
        counts = photons if name.startswith("undique") else spps
        pts = []
        for n in counts:
            d = data[(name, n)]
            err = pixel_errors(d["imgs"], lit)
            cpu = float(np.mean(d["cpu"]))
            pts.append({"count": n, "cpu_s": cpu, "cpu_s_replicas": d["cpu"], "wall_s_replicas": d["wall"], **err})
            unit = "photons" if name.startswith("undique") else f"spp ({d['spp_used']})"
            line = f"  {name:24s} {n:>8d} {unit:12s} CPU {cpu:7.3f} s  median {err['median']:.4f}  ring {err['ring']:.4f}  rms {err['rms']:.4f}"
            if d["mc_wall"]:
                pts[-1]["monte_carlo_wall_s"] = float(np.mean(d["mc_wall"]))
                pts[-1]["interactions_per_photon"] = float(np.mean(d["interactions"]) / n)
                line += f"  (Monte Carlo {np.mean(d['mc_wall']):.3f} s wall, {np.mean(d['interactions']) / n:.1f} interactions/photon)"
            print(line, flush=True)
        results[name] = {"points": pts}
        for metric in ("median", "ring", "rms"):
            results[name][metric] = fit([(q["cpu_s"], q[metric]) for q in pts])

    # Direct mode: measured, then the Poisson estimate.
    u_best_mean = np.mean(u_best, axis=0)
    launched = data[("undique semi-analytic", max(photons))]["summary"]["energy_budget_j"]["launched_j"]
    pix_med = float(np.median(u_best_mean[lit]))
    for n in direct_photons:
        d = data[("undique direct", n)]
        scores = int(sum((i > 0).sum() for i in d["imgs"]))
        cpu_per_photon = float(np.mean(d["cpu"])) / n
        photons_5 = 1.0 / (TARGET**2 * pix_med / launched)
        results["undique direct"] = {
            "measured": {"photons": n, "cpu_s": float(np.mean(d["cpu"])), "pixel_scores_in_all_replicas": scores},
            "estimate": {"median_lit_pixel_capture_probability": pix_med / launched, "photons_to_5pct": photons_5, "cpu_s_to_5pct": photons_5 * cpu_per_photon},
        }
        print(
            f"  undique direct           {n:>8d} photons      CPU {np.mean(d['cpu']):7.3f} s  {scores} pixel scores in {R} renders; Poisson estimate: "
            f"capture probability {pix_med / launched:.2e} per photon in the median lit pixel -> {photons_5:.2e} photons, {photons_5 * cpu_per_photon:.2e} CPU s to 5 %"
        )

    print(f"\nCPU seconds to a {TARGET:.0%} per-pixel error. 'all': error = k/sqrt(CPU) fitted to all points (issue #17); 'top': the same")
    print("law through the largest count alone; 'local': the power law through the two points that bracket 5 % (else the two largest counts),")
    print("with its slope: neither renderer is on the 1/sqrt law yet, so the three differ")
    print(f"  {'':24s} {'median: all':>11s} {'top':>8s} {'local':>8s} {'slope':>6s}   {'ring: all':>9s} {'top':>8s} {'local':>8s} {'slope':>6s}")
    for name in names:
        g = results[name]
        print(
            f"  {name:24s} {g['median']['sqrt_law']:11.2f} {g['median']['sqrt_law_top']:8.2f} {g['median']['local']:8.2f} {g['median']['local_slope']:+6.2f}   "
            f"{g['ring']['sqrt_law']:9.2f} {g['ring']['sqrt_law_top']:8.2f} {g['ring']['local']:8.2f} {g['ring']['local_slope']:+6.2f}"
        )
    print(f"  {'undique direct':24s} {results['undique direct']['estimate']['cpu_s_to_5pct']:11.2e}   (Poisson estimate, any metric)")
    u = results["undique semi-analytic"]
    figs = [(m, f) for m in ("median", "ring") for f in ("sqrt_law", "sqrt_law_top", "local")]
    print("\nratio Mitsuba CPU s / Undique semi-analytic CPU s, to 5 %:")
    print(f"  {'sampler':12s} {'median: all':>11s} {'top':>6s} {'local':>7s}   {'ring: all':>9s} {'top':>6s} {'local':>7s}")
    ratios = {}
    for s in samplers:
        g = results[f"mitsuba {s}"]
        ratios[s] = {f"{m}_{f}": g[m][f] / u[m][f] for m, f in figs}
        r_ = ratios[s]
        print(
            f"  {s:12s} {r_['median_sqrt_law']:11.2f} {r_['median_sqrt_law_top']:6.2f} {r_['median_local']:7.2f}   "
            f"{r_['ring_sqrt_law']:9.2f} {r_['ring_sqrt_law_top']:6.2f} {r_['ring_local']:7.2f}"
        )
    best = {f"{m}_{f}": min(samplers, key=lambda s: results[f"mitsuba {s}"][m][f]) for m, f in figs}
    print("  against the best sampler for each figure: " + ", ".join(f"{k} {ratios[b][k]:.2f} ({b})" for k, b in best.items()) + "; issue #17 asks for >= 4")
    report["results"] = results
    report["ratios"] = ratios
    report["best_sampler"] = best
    report["loadavg_end"] = os.getloadavg()
    report["run_wall_s"] = time.perf_counter() - t_start
    print(f"load average at the end {os.getloadavg()[0]:.2f}; the run took {report['run_wall_s']:.0f} s")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(report, f, indent=1)


if __name__ == "__main__":
    main()
