"""``snakemake --lint`` with every lint an error but the one the project answers by design.

Snakemake suggests a conda environment or container per rule; this project pins every
package in pyproject.toml and runs all rules in the one venv that the README's commands
make, so that lint is reported once and does not fail. Any other lint fails, printed with
Snakemake's own explanation.
"""

from __future__ import annotations

import re
import subprocess
import sys

ANSWERED = {"Specify a conda environment or container for each rule."}


def lints(output: str) -> list[tuple[str, str]]:
    """(where, title) of every lint in ``snakemake --lint``'s text output."""
    found, where = [], ""
    for line in output.splitlines():
        if line.startswith("Lints for "):
            where = line.removeprefix("Lints for ").rstrip(":")
        match = re.match(r"^    \* (.+?):?$", line)
        if match:
            found.append((where, match[1].rstrip(":")))
    return found


def main() -> int:
    run = subprocess.run([sys.executable, "-m", "snakemake", "--lint"], capture_output=True,
                         text=True, check=False)
    output = run.stdout + run.stderr
    found = lints(output)
    failing = [(where, title) for where, title in found if title not in ANSWERED]
    answered = len(found) - len(failing)
    if failing or (run.returncode != 0 and not found):
        print(output)
        for where, title in failing:
            print(f"snakemake --lint: {where}: {title}", file=sys.stderr)
        return 1
    print(f"snakemake --lint: clean ({answered} rules without a conda environment: "
          "the project's one pinned venv instead)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
