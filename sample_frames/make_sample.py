"""Regenerate the shipped sample movie and its ground truth.

The sample is the paper's fig. 5 case, the medium cap released at 23 deg on
the empty rough plane, seen by a synthetic camera:

1. the scene ``scene.toml`` (the paper's medium cap, 23 deg) is simulated on a
   fine grid (``FINE_DX_M``) with ``sim.run.simulate``, a frame every
   ``FRAME_DT_S`` until the mass is at rest;
2. every frame's thickness is resampled onto the camera's pixel grid (plane
   coordinates of pixel column j, row i: ``x = (j - ORIGIN_PX[0]) PIXEL_M``,
   ``y = (i - ORIGIN_PX[1]) PIXEL_M``, the release point at ``ORIGIN_PX``);
3. ``moire.synth.render`` draws the reference image (flat plane), the plate
   image (a ``PLATE_MM`` plate on the flat plane) and the frames: first
   ``N_PRE`` frames of the cap at rest before the release, then the flow;
4. written here: ``reference.png``, ``plate.png``, ``frames/frame_NNN.png``,
   ``truth.h5`` (the thickness each pixel sees, a thickness movie with
   time 0 at the release, pre-release frames at negative times) and
   ``sample.json`` (what ``moire process`` needs to know, and the ground
   truth's deposit figures).

Run from the repository root: ``python sample_frames/make_sample.py``
(about a minute or two on 2 cores; ``--dx-mm`` trades accuracy for time).
Nothing here is random beyond the fixed seeds, so the output is reproducible
for a given NumPy/SciPy/Numba version.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

#: Camera: pixel size on the plane (m), image size (columns, rows), release point (px).
PIXEL_M = 1.0e-3
SHAPE_PX = (500, 270)
ORIGIN_PX = (90.0, 134.5)
#: Projected grid: period (px) and projector angle from the plane normal (rad).
PERIOD_PX = 8.0
PROJECTOR_ANGLE_RAD = float(np.arctan(0.3))
#: The simulation that stands for the experiment: the finite-volume scheme on a
#: grid finer than the scene's, so that the demo's model (the scene as it is,
#: whatever scheme "auto" picks) differs from it as a model differs from a
#: measurement - by its own discretisation, not by a copy of the same numbers.
FINE_SCHEME = "godunov"
FINE_DX_M = 1.0e-3
FRAME_DT_S = 0.12
#: Frames of the cap at rest before the release.
N_PRE = 2
#: Calibration plate: thickness (mm) and pixel box (x0, y0, x1, y1) in the plate image.
PLATE_MM = 10.0
PLATE_BOX_PX = (300, 95, 380, 175)
SEED = 2002


def camera_grid() -> tuple[np.ndarray, np.ndarray]:
    """Plane coordinates (m) of the camera's pixel columns and rows."""
    nx, ny = SHAPE_PX
    x = (np.arange(nx) - ORIGIN_PX[0]) * PIXEL_M
    y = (np.arange(ny) - ORIGIN_PX[1]) * PIXEL_M
    return x, y


def to_camera(h: np.ndarray, xs: np.ndarray, ys: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear resampling of a simulation field (m) onto the camera's pixels (0 off the domain)."""
    from scipy import ndimage

    X, Y = np.meshgrid(x, y)
    cols = (X - xs[0]) / (xs[1] - xs[0])
    rows = (Y - ys[0]) / (ys[1] - ys[0])
    out = ndimage.map_coordinates(np.asarray(h, dtype=np.float64), [rows, cols], order=1, mode="constant", cval=0.0)
    return np.clip(out, 0.0, None)


def simulate(dx_m: float):
    """The fine simulation of the sample scene (frames every FRAME_DT_S)."""
    from sim.run import simulate as run
    from sim.scene import load_scene

    scene = load_scene(HERE / "scene.toml", overrides=[f"numerics.dx_m={dx_m}", f"numerics.output_every_s={FRAME_DT_S}",
                                                      f'numerics.scheme="{FINE_SCHEME}"'])
    return scene, run(scene)


def main(argv=None) -> int:
    import cv2

    from moire.movie import MovieWriter, deposit_figures
    from moire.synth import CameraModel, FringeGeometry, plate_profile, render

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dx-mm", type=float, default=FINE_DX_M * 1e3, help="grid of the fine simulation (mm)")
    ap.add_argument("-o", "--output", default=str(HERE), help="folder to write (default: this one)")
    args = ap.parse_args(argv)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    if out.resolve() != HERE and not (out / "scene.toml").exists():
        shutil.copy(HERE / "scene.toml", out / "scene.toml")

    t0 = time.perf_counter()
    scene, res = simulate(args.dx_mm * 1e-3)
    movie = res.movie
    t_sim = time.perf_counter() - t0
    print(f"simulated ({res.scheme}) {movie.shape[0]} frames on {movie.shape[2]}x{movie.shape[1]} cells in {t_sim:.1f} s "
          f"(rest at {res.figures.get('time_to_rest_s', float('nan')):.2f} s)", file=sys.stderr)

    x, y = camera_grid()
    geom = FringeGeometry(period_px=PERIOD_PX, direction_rad=0.0, pixel_size_m=PIXEL_M,
                          projector_angle_rad=PROJECTOR_ANGLE_RAD, phase0_rad=0.3)
    cam = CameraModel()
    shape = (SHAPE_PX[1], SHAPE_PX[0])
    h_cam = [to_camera(h, movie.x, movie.y, x, y) for h in movie.thickness]
    times = [(-N_PRE + k) * FRAME_DT_S for k in range(N_PRE)] + [float(t) for t in movie.time]
    fields = [h_cam[0]] * N_PRE + h_cam

    frames_dir = out / "frames"
    if frames_dir.exists():
        shutil.rmtree(frames_dir)
    frames_dir.mkdir()
    ref = render(None, geom, cam, shape=shape, seed=SEED, frame_seed=SEED + 1)
    cv2.imwrite(str(out / "reference.png"), ref.image)
    plate = render(plate_profile(shape, PLATE_BOX_PX, PLATE_MM * 1e-3), geom, cam, seed=SEED, frame_seed=SEED + 2)
    cv2.imwrite(str(out / "plate.png"), plate.image)

    truth_tmp = out / "truth.h5"
    with MovieWriter(truth_tmp, x, y, kind="simulation", angle_deg=scene.plane.angle_deg,
                     parameters={"scene": scene.to_dict(), "note": "thickness seen by each camera pixel "
                                 "(ground truth of the sample frames)"},
                     fields=("shadow",), extra_specs={"shadow": ("uint8", "1", "1 where the projector cannot reach")},
                     gzip_level=4) as w:
        for k, (t, h) in enumerate(zip(times, fields)):
            fr = render(h, geom, cam, seed=SEED, frame_seed=SEED + 1000 + k)
            cv2.imwrite(str(frames_dir / f"frame_{k:03d}.png"), fr.image)
            # 0.1 um steps: far below any measurement error, and compresses tenfold better
            w.append(t, np.round(fr.thickness, 7).astype(np.float32), shadow=fr.shadow.astype(np.uint8))
        figs = deposit_figures(fields[-1], x, y, time_to_rest_s=res.figures.get("time_to_rest_s"))
        w.set_attrs(**figs)

    meta = {
        "description": "Synthetic fringe-projection movie of the medium cap released at 23 deg "
                       "(the paper's fig. 5 case), rendered with moire.synth from a sim.run simulation.",
        "scene": "scene.toml",
        "angle_deg": float(scene.plane.angle_deg),
        "pixel_size_mm": PIXEL_M * 1e3,
        "fps": 1.0 / FRAME_DT_S,
        "downslope": "+x",
        "release_frame": N_PRE,
        "origin_px": list(ORIGIN_PX),
        "plate_thickness_mm": PLATE_MM,
        "plate_roi_px": list(PLATE_BOX_PX),
        "period_px": PERIOD_PX,
        "projector_angle_deg": float(np.degrees(PROJECTOR_ANGLE_RAD)),
        "n_frames": len(times),
        "fine_dx_m": args.dx_mm * 1e-3,
        "fine_scheme": res.scheme,
        "seed": SEED,
        "truth_deposit": figs,
        "simulation_figures": {k: v for k, v in res.figures.items() if isinstance(v, (int, float))},
    }
    (out / "sample.json").write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n")
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    print(f"wrote {len(times)} frames to {out} ({size / 1e6:.1f} MB) in {time.perf_counter() - t0:.1f} s",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
