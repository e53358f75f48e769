"""Times JaxMARL's own IPPO-FF (``baselines/IPPO/ippo_ff_mpe.py``) on MPE_simple_spread_v3 for one
schedule; run by benchmarks/jaxmarl_side_by_side.py inside .venv-jaxmarl (see setup.sh there).

    .venv-jaxmarl/bin/python benchmarks/jaxmarl/ippo_ff.py --jaxmarl-src PATH --num-envs 4096
        --num-steps 25 --epochs 1 --minibatches 4 --lr 2e-3 --updates 40

The baseline's ``make_train`` is imported from the checkout unchanged, with the baseline's own
config file and only the schedule keys replaced (NUM_ENVS, NUM_STEPS, UPDATE_EPOCHS,
NUM_MINIBATCHES, LR, and TOTAL_TIMESTEPS = updates x envs x steps). The train function is
compiled ahead of time (jax.jit(...).lower(...).compile(), timed apart), then one call of the
compiled function is timed to its last result (block_until_ready): env steps/s of training,
rollouts and updates, one seed (the baseline's main vmaps NUM_SEEDS of them; one is the like of a
spreadlab run). W&B is initialised disabled, so the baseline's per-update logging callback does
nothing but cross to the host, as it does in the baseline. Prints one JSON line.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time
from pathlib import Path


def fail(message: str) -> None:
    print(f"ippo_ff.py: {message}", file=sys.stderr)
    raise SystemExit(2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jaxmarl-src", type=Path, required=True, help="a JaxMARL checkout")
    parser.add_argument("--num-envs", type=int, required=True)
    parser.add_argument("--num-steps", type=int, required=True, help="rollout steps per update")
    parser.add_argument("--epochs", type=int, required=True)
    parser.add_argument("--minibatches", type=int, required=True)
    parser.add_argument("--lr", type=float, required=True)
    parser.add_argument("--updates", type=int, required=True, help="updates timed")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    baseline = args.jaxmarl_src / "baselines" / "IPPO"
    script, config_file = baseline / "ippo_ff_mpe.py", baseline / "config" / "ippo_ff_mpe.yaml"
    for path in (script, config_file):
        if not path.is_file():
            fail(f"--jaxmarl-src {args.jaxmarl_src}: no {path.relative_to(args.jaxmarl_src)}")
    for name in ("num_envs", "num_steps", "epochs", "minibatches", "updates"):
        if getattr(args, name) < 1:
            fail(f"--{name.replace('_', '-')} must be >= 1")

    import jax
    import wandb
    from omegaconf import OmegaConf

    spec = importlib.util.spec_from_file_location("ippo_ff_mpe", script)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)

    config = OmegaConf.to_container(OmegaConf.load(config_file))
    assert isinstance(config, dict)
    config.update(
        NUM_ENVS=args.num_envs,
        NUM_STEPS=args.num_steps,
        UPDATE_EPOCHS=args.epochs,
        NUM_MINIBATCHES=args.minibatches,
        LR=args.lr,
        TOTAL_TIMESTEPS=args.updates * args.num_envs * args.num_steps,
    )
    wandb.init(mode="disabled")
    rng = jax.random.PRNGKey(args.seed)
    start = time.perf_counter()
    compiled = jax.jit(module.make_train(config)).lower(rng).compile()
    compile_s = time.perf_counter() - start
    start = time.perf_counter()
    out = compiled(rng)
    jax.block_until_ready(out)
    train_s = time.perf_counter() - start
    steps = config["NUM_UPDATES"] * args.num_envs * args.num_steps
    returns = out["metrics"]["returned_episode_returns"]
    print(json.dumps({
        "env_steps": int(steps), "train_s": train_s, "steps_per_s": steps / train_s,
        "compile_s": compile_s, "updates": int(config["NUM_UPDATES"]),
        "last_episode_return": float(returns[-1].mean()),
        "jax": jax.__version__, "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
    }))  # fmt: skip


if __name__ == "__main__":
    main()
