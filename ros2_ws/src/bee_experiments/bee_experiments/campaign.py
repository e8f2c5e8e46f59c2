"""Entry point ``campaign``: the perching campaign (same as ``./bee perch``)."""
import sys

from bee_experiments import experiments


def main(argv=None) -> int:
    return experiments.main(["perch"] + list(sys.argv[1:] if argv is None else argv))


if __name__ == "__main__":
    raise SystemExit(main())
