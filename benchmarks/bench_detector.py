"""Detector timings on the CPU: per-image inference of each model at the sizes used, and
(optionally) training seconds per epoch on a dataset. Prints figures; asserts nothing.

    .venv/bin/python benchmarks/bench_detector.py [--sizes 800 512 320] [--repeats 3]
        [--dataset DATASET --epochs 1 --arch mobilenet --image dolp --image-size 512 [--crop-size 256]]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time


def bench_inference(sizes, repeats: int, channels: int, threads: int, proposals: int | None) -> None:
    import torch

    from detector.model import build_model
    from detector.train import proposal_kwargs

    torch.set_num_threads(threads)
    print(f"inference, CPU, {threads} thread(s), {channels}-channel input, untrained weights, "
          f"{'default' if proposals is None else proposals} proposals, min and median of {repeats} after 1 warm-up "
          f"(aspect 2048:1500 as the paper's per-angle images)")
    for arch in ("mobilenet", "r50"):
        for size in sizes:
            torch.manual_seed(0)
            model = build_model(arch, 2, channels, [0.5] * channels, [0.25] * channels, size,
                                **proposal_kwargs(proposals)).eval()
            x = [torch.rand(channels, int(round(size * 1500 / 2048)), size)]
            times = []
            with torch.no_grad():
                model(x)
                for _ in range(repeats):
                    t0 = time.perf_counter()
                    model(x)
                    times.append(time.perf_counter() - t0)
            times.sort()
            # min is the figure least disturbed by other processes on shared cores
            print(f"  {arch:9s} {size:4d} px  min {times[0]:.3f} s/image, median {times[len(times) // 2]:.3f}")


def bench_training(dataset: str, epochs: int, arch: str, representation: str, image_size: int,
                   batch_size: int, augment: str, proposals: int | None, crop_size: int | None = None) -> None:
    from detector.train import TrainConfig, proposal_kwargs, train

    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        res = train(TrainConfig(dataset=dataset, out=out, representation=representation, augment=augment,
                                model=arch, epochs=epochs, image_size=image_size, batch_size=batch_size,
                                progress=False, device="cpu", detector_kwargs=proposal_kwargs(proposals),
                                crop_size=crop_size, cache=True))
        total = time.perf_counter() - t0
    for h in res["history"]:
        window = f"{crop_size} px windows" if crop_size else "whole frames"
        print(f"training {arch} {representation} {image_size} px ({window}) batch {batch_size} augment {augment}: "
              f"epoch {h['epoch']} {h['train_seconds']:.1f} s for {h['steps']} step(s), loss {h['loss']:.3f}")
    print(f"  total incl. setup, validation and checkpoints: {total:.1f} s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[800, 512, 320], help="longer side, px")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--channels", type=int, default=3)
    ap.add_argument("--threads", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--proposals", type=int, default=None, help="RPN proposals per image (default torchvision's)")
    ap.add_argument("--dataset", default=None, help="moldsim dataset folder for the training benchmark")
    ap.add_argument("--epochs", type=int, default=1)
    ap.add_argument("--arch", "--model", dest="model", default="mobilenet", choices=["mobilenet", "r50"])
    ap.add_argument("--image", "--repr", dest="representation", default="dolp")
    ap.add_argument("--image-size", type=int, default=512)
    ap.add_argument("--batch-size", type=int, default=2)
    ap.add_argument("--augment", default="polar")
    ap.add_argument("--crop-size", type=int, default=None, help="train on windows of this side (px)")
    ap.add_argument("--skip-inference", action="store_true")
    args = ap.parse_args()
    if not args.skip_inference:
        bench_inference(args.sizes, args.repeats, args.channels, args.threads, args.proposals)
    if args.dataset:
        bench_training(args.dataset, args.epochs, args.model, args.representation, args.image_size,
                       args.batch_size, args.augment, args.proposals, args.crop_size)


if __name__ == "__main__":
    main()
