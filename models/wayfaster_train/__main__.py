"""The command line: ``python -m wayfaster_train {train,eval,export,recalibrate,learn,label-shard} …``."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    cmds = ("train", "eval", "export", "recalibrate", "learn", "label-shard")
    if not argv or argv[0] not in cmds:
        print(f"usage: python -m wayfaster_train {{{','.join(cmds)}}} [options]   (each takes --help)", file=sys.stderr)
        sys.exit(0 if argv and argv[0] in ("-h", "--help") else 2)
    cmd, rest = argv[0], argv[1:]
    if cmd == "train":
        from .train import main as run
    elif cmd == "eval":
        from .evaluate import main as run
    elif cmd == "recalibrate":
        from .recalibrate import main as run
    elif cmd == "learn":
        from .learn import main as run
    elif cmd == "label-shard":
        from .label_shard import main as run
    else:
        from .export import main as run
    run(rest)


if __name__ == "__main__":
    main()
