"""Multi-head output functions: grouped by task (what MultiHead does) against one batched
einsum over all heads. Writes JSON with the median forward and forward+backward times.

    python benchmarks/heads.py --out benchmarks/results/heads.json
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from rllib_moore.modules.heads import MultiHead


def batched_all_heads(head: MultiHead, v: torch.Tensor, task_id: torch.Tensor) -> torch.Tensor:
    """Every head on every sample as batched matmuls, then each sample's own head picked."""
    w1 = torch.stack([h[0].weight.T for h in head.heads])  # [T, d, h]
    b1 = torch.stack([h[0].bias for h in head.heads])  # [T, h]
    w2 = torch.stack([h[2].weight.T for h in head.heads])  # [T, h, out]
    b2 = torch.stack([h[2].bias for h in head.heads])  # [T, out]
    hidden = torch.tanh(torch.einsum("bd,tdh->bth", v, w1) + b1)  # [B, T, h]
    hidden = hidden[torch.arange(len(v)), task_id]  # [B, h]
    return torch.bmm(hidden.unsqueeze(1), w2[task_id]).squeeze(1) + b2[task_id]


def median_ms(fn, repeats: int) -> float:
    for _ in range(3):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return sorted(times)[len(times) // 2] * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rows = []
    for num_tasks in (3, 7):
        head = MultiHead(num_tasks, 1024, 7, hidden=128)
        for batch in (3, 48, 768):
            v = torch.randn(batch, 1024)
            task_id = torch.randint(0, num_tasks, (batch,))
            assert torch.allclose(head(v, task_id), batched_all_heads(head, v, task_id), atol=1e-5)
            repeats = 30 if batch == 768 else 200
            row = {"num_tasks": num_tasks, "batch": batch}
            for name, fn in (("grouped", head), ("batched_all_heads", lambda a, b: batched_all_heads(head, a, b))):
                with torch.no_grad():
                    row[f"{name}_forward_ms"] = median_ms(lambda: fn(v, task_id), repeats)
                row[f"{name}_forward_backward_ms"] = median_ms(lambda: fn(v, task_id).sum().backward(), repeats)
            row["speedup_forward_backward"] = row["batched_all_heads_forward_backward_ms"] / row["grouped_forward_backward_ms"]
            rows.append(row)
            print(row, flush=True)
    with open(args.out, "w") as f:
        json.dump({"threads": args.threads, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
