"""``fz train``: train FZNet on PROX-layout sets with ground-truth bodies.

    fz train --data DIR [--data DIR2 ...] [--out assets/fznet] [--epochs N] [--resume]
             [--seed S] [--device auto|cpu|cuda]

* the per-frame data are cached once (``dataset.build_cache``); 20 % of the recordings are held
  out (``--holdout``) for the held-out loss;
* every epoch: a tqdm bar with the running loss, then the held-out loss (fixed draws, no
  augmentation, eval mode); the best epoch's weights go to ``OUT/fznet.pt`` + ``OUT/fznet.json``;
* a resumable checkpoint (model, optimiser, schedule, random states, history) is written after
  every epoch to ``--checkpoint`` (default: the engine cache, ``<cache>/fznet/runs/<hash of OUT>/
  checkpoint.pt``, so that ``assets/`` only gets the small weights); ``--resume`` continues it;
* at the end the free-zone accuracy on the held-out frames is measured and ``OUT/MODEL_CARD.md``
  written (``--no-card`` skips it).
"""
from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import FZError, InputFileError, ParameterError

log = logging.getLogger(__name__)


@dataclass
class TrainOptions:
    data: list
    out: str
    epochs: int = 45
    resume: bool = False
    overwrite: bool = False
    seed: int = 0
    device: str = "auto"
    batch_size: int = 4
    lr: float = 5e-4
    lr_step: int = 0            # epochs per halving of the learning rate (0: epochs // 2)
    holdout: float = 0.2
    frame_step: int = 1
    cache: str | None = None
    checkpoint: str | None = None
    threads: int = 2
    max_minutes: float = 0.0    # stop (resumably) after this much wall time; 0 = no limit
    max_steps: int = 0          # stop after this many optimiser steps in this call (tests); 0 = none
    progress: bool = True
    card: bool = True
    net: dict = field(default_factory=dict)    # FZNetConfig overrides
    datacfg: dict = field(default_factory=dict)   # DataConfig overrides
    command: str = ""


def resolve_device(name: str):
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ParameterError("--device cuda: no CUDA device is available (use --device auto or cpu)")
    if name not in ("cpu", "cuda"):
        raise ParameterError(f"--device must be auto, cpu or cuda, got {name!r}")
    return torch.device(name)


def default_checkpoint(out) -> Path:
    from ..paths import cache_dir

    h = hashlib.sha1(str(Path(out).resolve()).encode()).hexdigest()[:12]
    return cache_dir() / "fznet" / "runs" / h / "checkpoint.pt"


def _fixed_batches(data, idx, seed, n_scene, n_body, n_queries, batch_size):
    rng = np.random.default_rng(seed)
    return [data.batch(idx[i:i + batch_size], rng, n_scene, n_body, n_queries, augment=False)
            for i in range(0, len(idx), batch_size)]


def evaluate_loss(model, batches, clamp: float, device, symmetric: bool = True) -> float:
    """Mean loss over fixed batches (eval mode, no dropout), weighted by batch size."""
    import torch

    from .network import fz_loss

    model.eval()
    tot, n = 0.0, 0
    with torch.no_grad():
        for s, b, q, t in batches:
            pred = model(s.to(device), b.to(device), q.to(device))
            tot += float(fz_loss(pred, t.to(device), clamp, symmetric)) * len(s)
            n += len(s)
    return tot / max(n, 1)


def train_fznet(opts: TrainOptions) -> dict:
    """Train (or resume) and return a summary dict (see ``fznet.json``'s ``info``). Uses
    ``opts.threads`` torch CPU threads while it runs (restored afterwards)."""
    import torch

    threads = torch.get_num_threads()
    try:
        return _train(opts)
    finally:
        torch.set_num_threads(threads)


def _train(opts: TrainOptions) -> dict:
    import torch

    from ..data.atomic import atomic_write_bytes, atomic_write_json
    from .dataset import DataConfig, FZNetData, build_cache
    from .inference import save_fznet
    from .network import FZNet, FZNetConfig, count_parameters, fz_loss

    if opts.epochs < 1 or opts.batch_size < 1:
        raise ParameterError("--epochs and --batch-size must be >= 1")
    device = resolve_device(opts.device)
    if device.type == "cpu" and opts.threads:
        torch.set_num_threads(int(opts.threads))
    out = Path(opts.out)
    ckpt_path = Path(opts.checkpoint) if opts.checkpoint else default_checkpoint(out)
    if ckpt_path.is_file() and not opts.resume and not opts.overwrite:
        raise FZError(f"{ckpt_path}: a training checkpoint for {out} exists; pass --resume to continue it "
                      "or --overwrite to start again")
    net_cfg = FZNetConfig(**opts.net)
    dcfg = DataConfig(**opts.datacfg)
    t_start = time.time()
    cache = build_cache(opts.data, dcfg, cache_folder=opts.cache, frame_step=opts.frame_step, seed=opts.seed,
                        progress=opts.progress)
    data = FZNetData(cache, dcfg)
    train_idx, val_idx = data.split(opts.holdout, opts.seed)
    if len(val_idx) == 0:
        log.warning("no held-out recordings (one recording only): the held-out loss uses the training frames")
        val_idx = train_idx
    n_q = dcfg.queries
    torch.manual_seed(opts.seed)
    model = FZNet(net_cfg).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=opts.lr)
    lr_step = opts.lr_step or max(1, opts.epochs // 2)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=lr_step, gamma=0.5)
    rng = np.random.default_rng(opts.seed)
    history, best, best_epoch, start, steps_total = [], math.inf, -1, 0, 0
    if opts.resume and ckpt_path.is_file():
        try:
            ck = torch.load(ckpt_path, map_location="cpu", weights_only=True)
            if ck.get("config") != net_cfg.to_dict():
                net_cfg = FZNetConfig.from_dict(ck["config"])
                model = FZNet(net_cfg).to(device)
                opt = torch.optim.Adam(model.parameters(), lr=opts.lr)
                sched = torch.optim.lr_scheduler.StepLR(opt, step_size=lr_step, gamma=0.5)
            model.load_state_dict(ck["model"])
            opt.load_state_dict(ck["optimizer"])
            sched.load_state_dict(ck["scheduler"])
            torch.set_rng_state(ck["torch_rng"])
            rng.bit_generator.state = json.loads(ck["numpy_rng"])
            history = json.loads(ck["history"])
            best, best_epoch, start = ck["best"], ck["best_epoch"], ck["epoch"] + 1
            steps_total = ck.get("steps", 0)
        except Exception as e:
            raise InputFileError(ckpt_path, f"cannot resume from this checkpoint ({type(e).__name__}: {e}); "
                                 "pass --overwrite to start again") from e
        if list(json.loads(ck.get("val_idx", "[]"))) not in ([], [int(i) for i in val_idx]):
            raise InputFileError(ckpt_path, "the checkpoint was trained with another data split (other --data, "
                                 "--holdout or --seed); pass --overwrite to start again")
        log.info("resuming %s at epoch %d", ckpt_path, start + 1)
    val_batches = _fixed_batches(data, val_idx, opts.seed + 1000, net_cfg.scene_points, net_cfg.body_points, n_q,
                                 opts.batch_size)
    base_info = {
        "data": [str(Path(d).resolve()) for d in opts.data], "cache": str(cache),
        "frames": {"total": len(data), "train": int(len(train_idx)), "held_out": int(len(val_idx)),
                   "recordings": int(len(data.rec_names)),
                   "held_out_recordings": sorted({data.recording(i) for i in val_idx})},
        "data_config": dcfg.to_dict(), "seed": opts.seed, "batch_size": opts.batch_size, "lr": opts.lr,
        "lr_step": lr_step, "epochs_requested": opts.epochs, "device": str(device),
        "threads": torch.get_num_threads(), "torch": torch.__version__, "python": platform.python_version(),
        "machine": platform.machine(), "cpu_count": os.cpu_count(), "parameters": count_parameters(model),
        "command": opts.command,
    }
    steps_here = 0
    stopped = None
    for epoch in range(start, opts.epochs):
        t0 = time.time()
        model.train()
        perm = rng.permutation(train_idx)
        batches = [perm[i:i + opts.batch_size] for i in range(0, len(perm), opts.batch_size)]
        bar = None
        if opts.progress:
            from tqdm import tqdm

            bar = tqdm(total=len(batches), desc=f"fz train: epoch {epoch + 1}/{opts.epochs}", unit="batch",
                       leave=False, file=sys.stderr)
        run_loss, n_seen = 0.0, 0
        for bidx in batches:
            s, b, q, t = (x.to(device) for x in data.batch(bidx, rng, net_cfg.scene_points, net_cfg.body_points, n_q))
            opt.zero_grad(set_to_none=True)
            loss = fz_loss(model(s, b, q), t, net_cfg.clamp, net_cfg.signed)
            if not torch.isfinite(loss):
                raise FZError(f"fz train: the loss became {float(loss)} at epoch {epoch + 1} (lower --lr)")
            loss.backward()
            opt.step()
            run_loss += loss.item() * len(bidx)
            n_seen += len(bidx)
            steps_here += 1
            steps_total += 1
            if bar:
                bar.update(1)
                bar.set_postfix(loss=f"{run_loss / n_seen:.5f}")
            if opts.max_steps and steps_here >= opts.max_steps:
                stopped = "max_steps"
                break
        if bar:
            bar.close()
        sched.step()
        val = evaluate_loss(model, val_batches, net_cfg.clamp, device, net_cfg.signed)
        secs = time.time() - t0
        rec = {"epoch": epoch + 1, "train_loss": run_loss / max(n_seen, 1), "held_out_loss": val, "seconds": secs,
               "lr": opt.param_groups[0]["lr"], "steps": steps_total}
        history.append(rec)
        improved = val < best
        if improved:
            best, best_epoch = val, epoch + 1
            info = dict(base_info, best_epoch=best_epoch, held_out_loss=best, epochs_done=epoch + 1,
                        train_loss=rec["train_loss"], history=history,
                        train_seconds=sum(h["seconds"] for h in history))
            save_fznet(model, out / "fznet.pt", info)
        ck = {"model": model.state_dict(), "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
              "torch_rng": torch.get_rng_state(), "numpy_rng": json.dumps(rng.bit_generator.state),
              "history": json.dumps(history), "best": best, "best_epoch": best_epoch, "epoch": epoch,
              "steps": steps_total, "config": net_cfg.to_dict(), "val_idx": json.dumps([int(i) for i in val_idx])}
        import io

        buf = io.BytesIO()
        torch.save(ck, buf)
        atomic_write_bytes(ckpt_path, buf.getvalue())
        msg = (f"fz train: epoch {epoch + 1}/{opts.epochs}  loss {rec['train_loss']:.5f}  held-out {val:.5f}"
               f"{'  (best)' if improved else ''}  {secs:.0f} s")
        print(msg, file=sys.stderr if not opts.progress else sys.stdout, flush=True)
        if stopped:
            break
        if opts.max_minutes and (time.time() - t_start) / 60.0 >= opts.max_minutes:
            stopped = "max_minutes"
            break
    summary = dict(base_info, best_epoch=best_epoch, held_out_loss=best, epochs_done=len(history),
                   history=history, train_seconds=sum(h["seconds"] for h in history), stopped=stopped,
                   checkpoint=str(ckpt_path), weights=str(out / "fznet.pt"))
    # record the full history in the sidecar of the best weights
    side = out / "fznet.json"
    if side.is_file():
        d = json.loads(side.read_text())
        d["info"]["history"] = history
        d["info"]["epochs_done"] = len(history)
        d["info"]["train_seconds"] = summary["train_seconds"]
        d["info"]["stopped"] = stopped
        atomic_write_json(side, d)
    if opts.card and len(history) >= 1 and stopped != "max_steps":
        from .card import evaluate_free_zone, write_model_card

        metrics = evaluate_free_zone(out / "fznet.pt", data, val_idx, progress=opts.progress)
        write_model_card(out, metrics)
        summary["free_zone"] = metrics
    return summary


def register(p):
    p.add_argument("--data", action="append", required=True, metavar="DIR",
                   help="PROX-layout set with ground_truth/ (repeat for several sets)")
    p.add_argument("--out", default=None, help="output folder for fznet.pt / fznet.json / MODEL_CARD.md "
                   "(default: the shipped assets/fznet)")
    p.add_argument("--epochs", type=int, default=45, help="total epochs (default 45, the shipped run)")
    p.add_argument("--resume", action="store_true", help="continue the checkpoint of this --out")
    p.add_argument("--overwrite", action="store_true", help="start again even if a checkpoint exists")
    p.add_argument("--seed", type=int, default=0, help="random seed (split, sampling, init)")
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"], help="auto: a GPU when present")
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--lr", type=float, default=5e-4, help="Adam learning rate (halved every --lr-step epochs)")
    p.add_argument("--lr-step", type=int, default=0, help="epochs per halving (default: epochs / 2)")
    p.add_argument("--holdout", type=float, default=0.2, help="share of recordings held out (default 0.2)")
    p.add_argument("--frame-step", type=int, default=1, help="use every Nth frame (the reference: 30 on PROX)")
    p.add_argument("--queries", type=int, default=None, help="queries per sample (default 2048)")
    p.add_argument("--cache", default=None, help="folder for the data cache (default: the engine cache)")
    p.add_argument("--checkpoint", default=None, help="checkpoint file (default: under the engine cache)")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2)")
    p.add_argument("--max-minutes", type=float, default=0.0, help="stop after this many minutes (resumable)")
    p.add_argument("--no-card", action="store_true", help="do not evaluate / write MODEL_CARD.md at the end")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    for name, typ in (("hidden", int), ("latent", int), ("blocks", int), ("dec-width", int), ("dec-layers", int),
                      ("skip-at", int), ("dropout", float), ("scene-points", int), ("body-points", int),
                      ("clamp", float), ("pe-freqs", int)):
        p.add_argument(f"--{name}", type=typ, default=None, help=f"FZNet {name.replace('-', ' ')} (see the model card)")


def run(args):
    from ..paths import asset_path

    for d in args.data:
        if not Path(d).is_dir():
            raise InputFileError(d, "dataset folder not found")
    net = {k: getattr(args, k) for k in ("hidden", "latent", "blocks", "dec_width", "dec_layers", "skip_at", "dropout",
                                         "scene_points", "body_points", "clamp", "pe_freqs") if getattr(args, k) is not None}
    datacfg = {"queries": args.queries} if args.queries else {}
    out = args.out or str(asset_path("fznet"))
    opts = TrainOptions(data=list(args.data), out=out, epochs=args.epochs, resume=args.resume, overwrite=args.overwrite,
                        seed=args.seed, device=args.device, batch_size=args.batch_size, lr=args.lr, lr_step=args.lr_step,
                        holdout=args.holdout, frame_step=args.frame_step, cache=args.cache, checkpoint=args.checkpoint,
                        threads=args.threads, max_minutes=args.max_minutes, progress=not args.quiet,
                        card=not args.no_card, net=net, datacfg=datacfg,
                        command="fz train " + " ".join(sys.argv[2:] if len(sys.argv) > 2 and sys.argv[1] == "train"
                                                       else sys.argv[1:]))
    s = train_fznet(opts)
    print(f"fz train: {s['epochs_done']} epochs, best held-out loss {s['held_out_loss']:.5f} (epoch {s['best_epoch']}), "
          f"{s['train_seconds'] / 60:.1f} min; weights {s['weights']}")
    if "free_zone" in s:
        a = s["free_zone"]["overall"]
        print(f"fz train: held-out free zone IoU {a['iou']:.3f}, precision {a['precision']:.3f}, recall {a['recall']:.3f}, "
              f"body-vertex coverage {a['coverage']:.3f}")
    return 0
