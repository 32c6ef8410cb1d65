import sys

try:
    from herdrl.cli import main
except KeyboardInterrupt:  # Ctrl-C while importing: the same one line as during a command
    sys.stderr.write("herdrl: interrupted\n")
    sys.exit(130)

sys.exit(main())
