"""``scale``: a full mission on a world the size of RIT-18's training epoch, under 4 GB.

RIT-18's training orthomosaic is 9393 x 5642 px with 6 bands, about 3,200
cells of 128 px (73 x 44). The synthetic world is generated at that size;
``synthetic`` paints 3 or 4 bands (R, G, B, NIR), so the 6-band case
registers, for this benchmark only, a world ``synthetic6`` that appends two
bands derived from the four (a red-edge-like mean of red and NIR, and a
SWIR-like band that is dark on water and bright on bare ground), written
band by band into the 6-band array so that no second full copy exists. The
memory, not the look, is what this case is for: a 6-band map weighs 1.5x a
4-band one, in both epochs.

Two processes, so that each peak is its own: this one generates the world
(timed; its peak RSS is the generator's) and writes both epochs to ``.npy``
files; a fresh one runs the default pipeline (``fcn``, ``knn``, ``ipp``;
mission 1 by the bootstrap lawnmower) on them for ``--scale-missions``
missions, loading them as a file-based world (``rit18``, ``orthomosaic``)
would, with whole-map evaluation (tiled by the evaluation module) and
calibration on the autumn epoch. Figures: generation time and peak RSS, the
peak RSS of each mission (sampled every 50 ms), the pipeline's phase times,
and the mission process's peak RSS (``VmHWM``) against the 4 GiB bound.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import threading
import time
import types
from pathlib import Path

import numpy as np
from common import current_rss_mb, peak_rss_mb

from novelmap import hookimpl
from novelmap.interfaces import MapData, World, WorldSource
from novelmap.mission.run import run_pipeline
from novelmap.registry import Registry, make_plugin_manager
from novelmap_worlds.synthetic import SyntheticWorld

RIT18_TRAIN = (5642, 9393)  # (height, width) px of RIT-18's training epoch
BOUND_MIB = 4096
PHASES = ("fly", "train", "refit", "evaluate")


def cases(options) -> list[dict]:
    if options.quick:
        return [{"bands": 6, "height": 640, "width": 768, "quick": True}]
    bands = [int(b) for b in options.scale_bands.split(",")]
    if not set(bands) <= {4, 6}:
        raise SystemExit(f"--scale-bands: expected 4 and/or 6, got {options.scale_bands!r}")
    return [{"bands": b, "height": RIT18_TRAIN[0], "width": RIT18_TRAIN[1]} for b in bands]


def six_bands(data: MapData) -> MapData:
    """``data`` (4 bands) with a red-edge-like and a SWIR-like band appended."""
    h, w, _ = data.image.shape
    out = np.empty((h, w, 6), np.float32)
    # Row blocks keep every temporary small; the 4-band image is freed by the caller.
    for y in range(0, h, 512):
        src = data.image[y : y + 512]
        out[y : y + 512, :, :4] = src
        red, blue, nir = src[..., 0], src[..., 2], src[..., 3]
        out[y : y + 512, :, 4] = 0.5 * (red + nir)
        out[y : y + 512, :, 5] = np.clip(0.8 * red + 0.2 * blue - 0.3 * nir + 0.3, 0.0, 1.0)
    return MapData(out, data.labels)


class Timeline:
    """Samples this process's RSS every ``period`` s; mission ends mark its windows."""

    def __init__(self, period: float = 0.05) -> None:
        self.samples: list[tuple[float, float]] = []
        self.marks: list[tuple[str, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(period,), daemon=True)

    def _run(self, period: float) -> None:
        while not self._stop.wait(period):
            self.samples.append((time.perf_counter(), current_rss_mb()))

    def mark(self, name: str) -> None:
        self.marks.append((name, time.perf_counter()))

    def __enter__(self) -> Timeline:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()

    def peaks(self) -> dict[str, float]:
        """Highest sampled RSS between consecutive marks, keyed by the later mark."""
        out, start = {}, float("-inf")
        for name, t in self.marks:
            window = [rss for ts, rss in self.samples if start <= ts <= t]
            out[name] = max(window, default=0.0)
            start = t
        return out


def file_world_registry(folder: str, timeline: Timeline, figures: dict) -> Registry:
    """The built-in plugins, a world read from ``folder``'s ``.npy`` files, a mission-end hook."""

    class FileWorld(WorldSource):
        def load(self) -> World:
            t0 = time.perf_counter()
            meta = json.loads((Path(folder) / "world.json").read_text())
            epochs = {
                name: MapData(np.load(Path(folder) / f"{name}_image.npy"),
                              np.load(Path(folder) / f"{name}_labels.npy"))
                for name in ("survey", "calibration")
            }  # fmt: skip
            figures["load_s"] = time.perf_counter() - t0
            figures["loaded_rss_mb"] = current_rss_mb()
            timeline.mark("world")
            return World(
                survey=epochs["survey"],
                class_names=tuple(meta["class_names"]),
                ignore_index=meta["ignore_index"],
                calibration=epochs["calibration"],
                band_names=tuple(meta["band_names"]),
                name=meta["name"],
            )

    plugin = types.ModuleType("novelmap_bench_scale")

    @hookimpl
    def novelmap_register_worlds(register) -> None:
        register("bench_file_world", FileWorld, description="scale benchmark: .npy epochs")

    @hookimpl
    def novelmap_mission_finished(record: dict) -> None:
        timeline.mark(f"mission {record['mission']}")

    plugin.novelmap_register_worlds = novelmap_register_worlds
    plugin.novelmap_mission_finished = novelmap_mission_finished
    pm, provided_by = make_plugin_manager(autoload=False)
    pm.register(plugin, name="bench_scale")
    return Registry(pm, provided_by)


def generate(case: dict, folder: str) -> dict:
    """Generate the world, write it to ``folder``; time and peak RSS of the generation."""
    t0 = time.perf_counter()
    world = SyntheticWorld(height=case["height"], width=case["width"], bands=4).load()
    figures = {"generate_s": time.perf_counter() - t0, "generate_peak_rss_mb": peak_rss_mb()}
    survey, calibration = world.survey, world.calibration
    if case["bands"] == 6:
        survey, calibration = six_bands(survey), six_bands(calibration)
    bands = (*world.band_names, "red_edge", "swir")[: case["bands"]]
    for name, data in (("survey", survey), ("calibration", calibration)):
        np.save(Path(folder) / f"{name}_image.npy", data.image)
        np.save(Path(folder) / f"{name}_labels.npy", data.labels)
    meta = {
        "class_names": list(world.class_names),
        "ignore_index": world.ignore_index,
        "band_names": list(bands),
        "name": f"{world.name}-{case['bands']}band",
    }
    (Path(folder) / "world.json").write_text(json.dumps(meta))
    figures.update(
        generate_and_save_peak_rss_mb=peak_rss_mb(),
        map_shape=list(survey.image.shape),
        map_mb=survey.image.nbytes / 2**20,
        labels_dtype=str(survey.labels.dtype),
    )
    return figures


def fly_missions(folder: str, missions: int, threads: int, quick: bool) -> dict:
    """Run the pipeline on the saved world (call in a fresh process); its figures."""
    figures: dict = {}
    config = {"world": {"name": "bench_file_world"}, "missions": {"count": missions}}
    config["threads"] = threads
    overrides = ["segmenter.params.max_steps=2", "missions.energy=8"] if quick else []
    with Timeline() as timeline, tempfile.TemporaryDirectory(prefix="novelmap-scale-") as out:
        timeline.mark("start")
        registry = file_world_registry(folder, timeline, figures)
        t0 = time.perf_counter()
        result = run_pipeline(config, out=out, overrides=overrides, fresh=True, registry=registry)
        figures["run_wall_s"] = time.perf_counter() - t0
    peaks = timeline.peaks()
    figures["missions"] = [
        {
            "mission": r["mission"],
            "planner": r["planner"],
            "labelled_images": r["labelled_images"],
            "miou": r["miou"],
            "peak_rss_mb": peaks.get(f"mission {r['mission']}"),
            **{f"{p}_s": r["seconds"][p] for p in PHASES},
        }
        for r in result.records
    ]
    figures["mission_process_peak_rss_mb"] = peak_rss_mb()
    return figures


def run(case: dict, options) -> dict:
    quick = bool(case.get("quick"))
    missions = 2 if quick else options.scale_missions
    with tempfile.TemporaryDirectory(prefix="novelmap-scale-world-") as folder:
        figures = generate(case, folder)
        result = Path(folder) / "missions.json"
        cmd = [sys.executable, __file__, folder, str(missions), str(options.threads)]
        cmd += [str(int(quick)), str(result)]
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=folder)
        if proc.returncode != 0:
            raise RuntimeError(f"mission process failed: {proc.stderr.strip()[-2000:]}")
        figures.update(json.loads(result.read_text()))
    figures["grid_cells"] = (case["height"] // 128) * (case["width"] // 128)
    figures["bound_mib"] = BOUND_MIB
    figures["within_bound"] = figures["mission_process_peak_rss_mb"] < BOUND_MIB
    return figures


def summary(row: dict) -> str:
    if "error" in row:
        return f"{row['case']}: ERROR {row['error']}"
    c = row["case"]
    parts = [
        f"{c['height']}x{c['width']}x{c['bands']} ({row['grid_cells']} cells): "
        f"generate {row['generate_s']:.0f}s (peak {row['generate_peak_rss_mb']:.0f} MiB)"
    ]
    for m in row["missions"]:
        phases = ", ".join(f"{p} {m[f'{p}_s']:.0f}s" for p in PHASES)
        parts.append(f"m{m['mission']} {phases}, peak {m['peak_rss_mb']:.0f} MiB")
    parts.append(
        f"mission process peak {row['mission_process_peak_rss_mb']:.0f} MiB (bound {BOUND_MIB})"
    )
    return "; ".join(parts)


if __name__ == "__main__":  # the mission process started by run()
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import torch

    folder, missions, threads, quick, result = sys.argv[1:6]
    torch.set_num_threads(int(threads))
    out = fly_missions(folder, int(missions), int(threads), bool(int(quick)))
    Path(result).write_text(json.dumps(out))
