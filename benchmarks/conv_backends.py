"""The MiniGrid experts' forward (k = 2 and 4, no gradient) with oneDNN's and PyTorch's own CPU
convolution, at the env runners' and the learner's batch sizes, inside a Ray worker (where env
runners run, one torch thread). Writes JSON with the median times; ConvExperts picks the
faster backend by batch size (FastPaths.native_conv_max_rows, rllib_moore/modules/fast/network.py).

    python benchmarks/conv_backends.py --out benchmarks/results/conv_backends.json
"""

from __future__ import annotations

import argparse
import json

from rllib_moore.provenance import provenance
from timing import median_time

BATCHES = (3, 7, 12, 16, 48, 768)


def measure(repeats: int, num_experts: int) -> dict:
    """{batch: {backend: median microseconds}} of ConvExperts(k).net, measured in this process."""
    import torch

    from rllib_moore.modules.experts import ConvExperts
    from rllib_moore.modules.fast.conv import _native_convolution

    torch.manual_seed(0)
    net = ConvExperts(num_experts, (3, 7, 7)).net  # the layers alone, without ConvExperts' backend choice

    def median_us(fn, n: int) -> float:
        return median_time(fn, n, warmup=max(3, n // 20)) * 1e6

    out = {}
    with torch.no_grad():
        for batch in BATCHES:
            obs = torch.randint(0, 6, (batch, 3, 7, 7)).float()
            n = repeats if batch <= 48 else max(5, repeats // 40)
            onednn = median_us(lambda: net(obs), n)
            with _native_convolution():
                native = median_us(lambda: net(obs), n)
            out[str(batch)] = {"onednn_us": onednn, "native_us": native, "native_speedup": onednn / native}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=400)
    parser.add_argument("--out", required=True)
    args = parser.parse_args()

    import ray
    import torch

    from rllib_moore.modules.fast.network import FastPaths

    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    remote = ray.remote(num_cpus=1)(measure)
    in_worker = {f"k={k}": ray.get(remote.remote(args.repeats, k)) for k in (2, 4)}  # MT3's and MT7's k
    ray.shutdown()
    record = {
        "provenance": provenance(),
        "torch": torch.__version__,
        "native_conv_max_rows": FastPaths().native_conv_max_rows,
        "ray_worker": in_worker,
    }
    with open(args.out, "w") as f:
        json.dump(record, f, indent=1)
    for k, by_batch in in_worker.items():
        for batch, r in by_batch.items():
            print(f"{k} batch {batch:>4}: oneDNN {r['onednn_us']:8.0f} us, native {r['native_us']:8.0f} us, "
                  f"native {r['native_speedup']:.2f}x")


if __name__ == "__main__":
    main()
