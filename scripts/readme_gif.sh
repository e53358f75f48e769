#!/usr/bin/env bash
# Regenerate docs/media/agents.gif, the README's picture: the default `spreadlab train` (N = 3,
# seed 0) into runs/readme-gif (resumed if it was stopped, kept once finished), then
# `spreadlab render` of three of its final evaluation episodes.
# Usage: bash scripts/readme_gif.sh        (after `bash scripts/run.sh` or `bash scripts/test.sh`)
set -euo pipefail
cd "$(dirname "$0")/.."
RUN=runs/readme-gif
if [ ! -f "$RUN/eval/final_greedy.npz" ]; then
    if [ -f "$RUN/config.yaml" ]; then
        .venv/bin/spreadlab train --resume "$RUN"
    else
        .venv/bin/spreadlab train --run-dir "$RUN" seed=0
    fi
fi
mkdir -p docs/media
.venv/bin/spreadlab render "$RUN" --episodes 3 --fps 8 --output docs/media/agents.gif
