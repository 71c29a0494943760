"""Print command N (1-based) of the first code block under the README's "Quick start" heading."""

import pathlib
import sys

index = int(sys.argv[1])
text = pathlib.Path(__file__).resolve().parent.parent.joinpath("README.md").read_text()
section = text.split("## Quick start", 1)[1]
block = section.split("```", 2)[1]
commands = [line for line in block.splitlines()[1:] if line.strip()]
print(commands[index - 1])
