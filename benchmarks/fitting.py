"""The synthetic fitting benchmark, as a script (the same as `mi-face bench fit`).

    python benchmarks/fitting.py [--model builtin ict] [--cases 10] [--spp 256]
                                 [-o benchmarks/results]

Path-traced cases with known truth (`mi_face.data.synthetic`), fitted from the mean face
with exact and with noisy (2 px) landmarks; geometric, photometric and landmark errors and time
per image after each stage, next to the mean-face baseline. Writes fit_<model>.json and prints
the table.
"""

import sys

from mi_face.cli import main

if __name__ == "__main__":
    args = sys.argv[1:]
    if "-o" not in args and "--output" not in args:
        args += ["-o", "benchmarks/results"]
    raise SystemExit(main(["bench", "fit", *args]))
