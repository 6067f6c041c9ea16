#!/usr/bin/env python3
"""The Mitsuba 3 equivalent of an Undique fog-and-wall scene (tools/peer/).

The scene is built from the Undique TOML itself (tools/peer/fog_wall.toml by
default), so the two cannot drift apart. Only what both renderers can
represent the same way is accepted: one coaxial top-hat beam from a point at
the lens centre, one uniform Henyey-Greenstein cloud slab, a Lambertian
background plane, no targets, no analyzer, no gate, an on-axis camera at the
origin looking along +z, focused at infinity.

  Undique                              Mitsuba 3
  beam, point, top hat, divergence D   spot light at the lens centre, cutoff
                                       angle D/2, no falloff (beam_width =
                                       cutoff); intensity E/Omega, Omega the
                                       cone's solid angle, so that J/sr match
  camera, fov F, N x N pixels, small   perspective (pinhole) sensor, fov F on
  pupil focused at infinity            the x axis, N x N film, box filter
                                       (one sample feeds one pixel, as one
                                       Undique score does)
  cloud slab z0..z1, uniform, OD,      cube with a null BSDF around a
  albedo a, HG g, infinite across      homogeneous medium: sigma_t = OD /
                                       (z1 - z0), albedo a, hg g; lateral
                                       half-width LATERAL_M
  background plane at z = B, albedo r  rectangle at z = B facing the camera,
                                       diffuse reflectance r, half-width
                                       WALL_M
  volpath integrator, max_depth = -1 (no limit), Russian roulette from
  depth 5 (Mitsuba's default).

Units: with the spot's intensity in J/sr, Mitsuba's pixel value is the mean
radiance L over the pixel (J m^-2 sr^-1); Undique's pixel holds the energy
L * A_pupil * (pitch/f)^2 * cos^4(theta) (pupil area times the pixel's solid
angle, both foreshortened). `undique_units` converts, so the two images can
also be compared in absolute terms.

Usage as a module: `build(scene_toml, sampler, spp)` -> a dict for
mi.load_dict; `render(scene_dict, seed)` -> 2-D numpy image (row 0 = top).
Run as a script it renders one image and writes it as .npy.
"""

import argparse
import math
import sys
import tomllib

import numpy as np

VARIANT = "scalar_rgb"  # the PyPI wheel has no scalar_mono; grey media keep R = G = B
LATERAL_M = 300.0  # half-width of the fog box (Undique's slab is infinite)
WALL_M = 2000.0  # half-width of the wall rectangle (Undique's plane is infinite)
SAMPLERS = ("independent", "stratified", "multijitter", "orthogonal", "ldsampler")


def _mi():
    import mitsuba as mi

    if mi.variant() != VARIANT:
        mi.set_variant(VARIANT)
        # The orthogonal sampler warns each time it rounds the sample count
        # to a prime squared; compare.py prints the count it really used.
        mi.set_log_level(mi.LogLevel.Error)
    return mi


def scene_params(path):
    """The numbers of an Undique fog-and-wall scene, checked for what the
    Mitsuba twin can represent."""
    with open(path, "rb") as f:
        s = tomllib.load(f)
    if s.get("target"):
        raise ValueError("targets are not modelled in the Mitsuba twin")
    (src,) = s["source"]
    (cloud,) = s["cloud"]
    cam = s["camera"]
    if src["kind"] != "beam" or src.get("profile", "top_hat") != "top_hat" or src.get("diameter_m", 0.0) != 0.0:
        raise ValueError("only a point top-hat beam is modelled")
    if list(cam.get("position_m", [0, 0, 0])) != [0, 0, 0] or list(cam.get("direction", [0, 0, 1])) != [0, 0, 1]:
        raise ValueError("the camera must sit at the origin looking along +z")
    if list(src.get("position_m", [0, 0, 0])) != [0, 0, 0] or list(src.get("direction", [0, 0, 1])) != [0, 0, 1]:
        raise ValueError("the beam must leave the lens centre along the camera axis")
    if cam.get("focus_distance_m", math.inf) != math.inf or "gate" in cam or "polarizer_axis_deg" in cam:
        raise ValueError("camera: focus at infinity, no gate, no analyzer")
    if cloud.get("profile", "uniform") != "uniform" or cloud["phase"]["kind"] != "henyey_greenstein":
        raise ValueError("only a uniform Henyey-Greenstein cloud is modelled")
    z0, z1 = float(cloud["start_m"]), float(cloud["end_m"])
    if "optical_depth" in cloud:
        sigma_t = float(cloud["optical_depth"]) / (z1 - z0)
    else:
        sigma_t = float(cloud["extinction_per_m"])
    bg = s.get("background", {})
    return {
        "energy_j": float(src["pulse_energy_j"]),
        "divergence_rad": float(src["divergence_mrad"]) * 1e-3,
        "fov_rad": float(cam["fov_mrad"]) * 1e-3,
        "pixels": int(cam["pixels"]),
        "aperture_m": float(cam["aperture_diameter_m"]),
        "cloud_z": (z0, z1),
        "sigma_t": sigma_t,
        "albedo": float(cloud.get("single_scattering_albedo", 1.0)),
        "g": float(cloud["phase"]["g"]),
        "wall_z": float(s["range"]["background_m"]),
        "wall_albedo": float(bg.get("albedo", 0.1)),
    }


def build(scene_toml, sampler="independent", spp=16, params=None):
    """A Mitsuba 3 scene dict equivalent to the Undique scene."""
    mi = _mi()
    T = mi.ScalarTransform4f
    p = params or scene_params(scene_toml)
    half = 0.5 * p["divergence_rad"]
    solid_angle = 2.0 * math.pi * (1.0 - math.cos(half))
    cutoff_deg = math.degrees(half)
    z0, z1 = p["cloud_z"]
    look = T().look_at(origin=[0, 0, 0], target=[0, 0, 1], up=[0, 1, 0])
    return {
        "type": "scene",
        "integrator": {"type": "volpath", "max_depth": -1},
        "sensor": {
            "type": "perspective",
            "fov": math.degrees(p["fov_rad"]),
            "fov_axis": "x",
            "near_clip": 1e-3,
            "far_clip": 1e5,
            "to_world": look,
            "sampler": {"type": sampler, "sample_count": int(spp)},
            "film": {
                "type": "hdrfilm",
                "width": p["pixels"],
                "height": p["pixels"],
                "rfilter": {"type": "box"},
                "pixel_format": "rgb",
                "component_format": "float32",
            },
        },
        "light": {
            "type": "spot",
            "to_world": look,
            "intensity": {"type": "uniform", "value": p["energy_j"] / solid_angle},
            "cutoff_angle": cutoff_deg,
            # No falloff: Mitsuba's linear ramp from beam_width to cutoff is
            # made 1e-6 of the cone wide (equal angles would divide by zero).
            "beam_width": cutoff_deg * (1.0 - 1e-6),
        },
        "fog_medium": {
            "type": "homogeneous",
            "id": "fog",
            "sigma_t": p["sigma_t"],
            "albedo": p["albedo"],
            "phase": {"type": "hg", "g": p["g"]},
        },
        "fog_box": {
            "type": "cube",
            "to_world": T().translate([0, 0, 0.5 * (z0 + z1)]) @ T().scale([LATERAL_M, LATERAL_M, 0.5 * (z1 - z0)]),
            "bsdf": {"type": "null"},
            "interior": {"type": "ref", "id": "fog"},
        },
        "wall": {
            "type": "rectangle",
            # The rectangle faces +z; turned about x it faces the camera.
            "to_world": T().translate([0, 0, p["wall_z"]]) @ T().rotate([1, 0, 0], 180) @ T().scale([WALL_M, WALL_M, 1]),
            "bsdf": {"type": "diffuse", "reflectance": p["wall_albedo"]},
        },
    }


def undique_units(params):
    """Per-pixel factor from Mitsuba's mean radiance to Undique's energy (J)."""
    n = params["pixels"]
    t = math.tan(0.5 * params["fov_rad"])
    pitch_over_f = 2.0 * t / n
    c = (np.arange(n) + 0.5 - 0.5 * n) * pitch_over_f  # tan of the pixel centre's angle
    tx, ty = np.meshgrid(c, c)
    cos4 = 1.0 / (1.0 + tx**2 + ty**2) ** 2
    area = math.pi * params["aperture_m"] ** 2 / 4.0
    return area * pitch_over_f**2 * cos4


def render(scene_dict, seed):
    """Loads and renders; returns the image (row 0 = top) as float64."""
    mi = _mi()
    scene = mi.load_dict(scene_dict)
    img = mi.render(scene, seed=int(seed))
    return np.array(img, dtype=np.float64)[..., 0]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene", nargs="?", default="tools/peer/fog_wall.toml")
    ap.add_argument("--sampler", default="independent", choices=SAMPLERS)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default="mitsuba_fog.npy")
    a = ap.parse_args()
    _mi()
    import drjit as dr

    dr.set_thread_count(a.threads)
    img = render(build(a.scene, a.sampler, a.spp), a.seed)
    np.save(a.out, img)
    print(f"{a.out}: {img.shape}, mean radiance {img.mean():.6g}", file=sys.stderr)


if __name__ == "__main__":
    main()
