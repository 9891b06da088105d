"""Re-make the shipped sensor LiDAR segmenters (``make models-lidar``): domain-randomized
simulator data -> ``train-seg`` -> ``src/mapweave/models/urban_<sensor>_rangenet.{onnx,json}``.

    python scripts/make_lidar_models.py [hdl64 os1-64 mid360 vlp16] [--work runs/segdata]
        [--threads 1] [--epochs N]

For each sensor: ``mapweave train-seg-data residential WORK/rand_<sensor> --lidar L --randomize``
on the world seeds :data:`TRAIN_SEEDS` + :data:`VAL_SEED` (written once; seed 11 = bench and 23 =
tests are never used), then ``mapweave train-seg`` with the sensor's range image
(:data:`RECIPES`), validated on the last seed's sequence. The metadata ``train-seg`` writes gets
what the model pick and issue 16's seed check need: ``sensor`` (pattern, rows, field of view),
``training.world_seeds``, ``training.data_command``, ``training.scenario`` and
``training.randomization``; both files are then copied into the package. The commands are
printed and recorded exactly as run. Needs torch (the ``learn`` extra).
"""

from __future__ import annotations

import argparse
import json
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "src" / "mapweave" / "models"
TRAIN_SEEDS = (1, 2, 3, 4, 5, 6, 7, 8, 9, 10)
VAL_SEED = 12  # 11 (bench) and 23 (tests) are never trained on
SCENARIO = "residential"

#: sensor -> model name, range image (rows, cols, fov up, fov down), pattern, epochs, extra
#: train-seg-data options
RECIPES = {
    "hdl64": dict(name="urban_hdl64", rows=64, cols=512, up=2.0, down=-24.8, pattern="spinning",
                  epochs=6, data=["--foliage-depth", "0.6"]),
    "os1-64": dict(name="urban_os1_64", rows=64, cols=512, up=16.6, down=-16.6,
                   pattern="spinning", epochs=3),
    "mid360": dict(name="urban_mid360", rows=58, cols=344, up=52.0, down=-7.0, pattern="livox",
                   epochs=3),
    "vlp16": dict(name="urban_vlp16", rows=16, cols=1024, up=15.0, down=-15.0,
                  pattern="spinning", epochs=3),
}  # fmt: skip


def run(cmd: list[str]) -> str:
    """Run a command; its text as recorded (``mapweave ...``, without the venv's path)."""
    text = shlex.join(["mapweave", *cmd[1:]])
    print(text, flush=True)
    subprocess.run(cmd, check=True, cwd=ROOT)
    return text


def make(sensor: str, work: Path, threads: int, epochs: int | None) -> Path:
    r = RECIPES[sensor]
    mapweave = str(Path(sys.executable).with_name("mapweave"))
    data = work / f"rand_{sensor}"
    seeds = [*TRAIN_SEEDS, VAL_SEED]
    data_cmd = [mapweave, "train-seg-data", SCENARIO, str(data), "--lidar", sensor, "--randomize",
                "--agents", "1", "--duration", "20", "--stride", "4", "--overwrite"]  # fmt: skip
    for s in seeds:
        data_cmd += ["--seed", str(s)]
    data_cmd += r.get("data", [])
    if (data / "mapweave_simdata.json").is_file():
        data_text = shlex.join(["mapweave", *data_cmd[1:]])  # written before by this command
    else:
        data_text = run(data_cmd)
    out = work / f"{r['name']}_rangenet.onnx"
    val = f"{len(seeds) - 1:02d}"  # the sequence of VAL_SEED
    train_cmd = [mapweave, "train-seg", str(data), "--val", val,
                 "--epochs", str(epochs or r["epochs"]), "--rows", str(r["rows"]),
                 "--cols", str(r["cols"]), "--fov-up", str(r["up"]), "--fov-down", str(r["down"]),
                 "--elevation-rows",  # eq. 1's rows: transfer better than beam rows (measured)
                 "--threads", str(threads), "--out", str(out)]  # fmt: skip
    run(train_cmd)
    meta_path = out.with_suffix(".json")
    meta = json.loads(meta_path.read_text())
    sim = json.loads((data / "mapweave_simdata.json").read_text())
    meta["sensor"] = dict(pattern=r["pattern"], rows=r["rows"], fov_up_deg=r["up"],
                          fov_down_deg=r["down"])  # fmt: skip
    meta["training"].update(
        scenario=SCENARIO,
        lidar=sensor,
        world_seeds=sorted({int(row["seed"]) for row in sim["sequences"]}),
        data_command=data_text,
        randomization=sim.get("randomization"),
    )
    meta_path.write_text(json.dumps(meta, indent=1))
    for p in (out, meta_path):
        shutil.copyfile(p, MODELS / p.name)
    return MODELS / out.name


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("sensors", nargs="*", default=["hdl64", "os1-64", "mid360"])
    ap.add_argument("--work", type=Path, default=ROOT / "runs" / "segdata")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--epochs", type=int, help="override the recipe's epochs")
    a = ap.parse_args(argv)
    unknown = [s for s in a.sensors if s not in RECIPES]
    if unknown:
        ap.error(f"unknown sensor {unknown[0]!r} (known: {', '.join(RECIPES)})")
    a.work.mkdir(parents=True, exist_ok=True)
    for s in a.sensors:
        print(f"-> {make(s, a.work.resolve(), a.threads, a.epochs)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
