"""Environment throughput in one run: mpe2, our pettingzoo backend, SpreadEnv, VMAS.

    python benchmarks/env_throughput.py [--agents 3,10] [--envs 1,1024,4096,16384,65536]
                                        [--seconds 2] [--compile both|on|off] [--json]
                                        [--out runs/bench/env_throughput.json]

The same as ``spreadlab bench env``; prints a Markdown table with each figure's ratio to mpe2
measured in the same run, then whether the targets of the env issue were met, and writes them to
the results file ``--out`` (runs/bench/env_throughput.json) with the command, commit, date and
machine.
"""

import sys

from spreadlab.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "env", *sys.argv[1:]]))
