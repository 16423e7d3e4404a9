"""``python -m warpdeform.rigs [FOLDER]``: regenerate the example assets (default folder ``usd_examples``)."""

import sys

from warpdeform.rigs.synthetic import write_examples

for written_path in write_examples(sys.argv[1] if len(sys.argv) > 1 else "usd_examples"):
    print(written_path)
