import sys

try:
    from .cli import main
except KeyboardInterrupt:
    # Ctrl-C while the command's modules load (torch, zenoh): the same exit as later
    print("hfgat: interrupted", file=sys.stderr)
    sys.exit(130)

sys.exit(main())
