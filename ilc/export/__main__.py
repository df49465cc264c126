"""``python -m ilc.export PACKAGE_DIR MODEL OUT.fmu [--force]``: build one FMU.

Prints the FMU path and whether it was rebuilt; on a Modelica problem prints
the message on one line of stderr and exits 1 (usage errors exit 2).
"""

from __future__ import annotations

import argparse
import sys

from ilc.errors import ModelicaError

from .build import build_fmu, fmu_source_hash, source_hash


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m ilc.export",
        description="Export a Modelica model as an FMI 3.0 model-exchange FMU.",
        epilog="example: python -m ilc.export modelica/InjectionMoulding "
               "InjectionMoulding.InjectionUnit fmus/InjectionUnit.fmu")
    parser.add_argument("package_dir", help="package directory (with package.mo) or a .mo file")
    parser.add_argument("model", help="full dotted model name, e.g. Package.Model")
    parser.add_argument("out", help="output .fmu path")
    parser.add_argument("--force", action="store_true", help="rebuild even if up to date")
    args = parser.parse_args(argv)
    try:
        up_to_date = fmu_source_hash(args.out) == source_hash(args.package_dir, args.model)
        path = build_fmu(args.package_dir, args.model, args.out, force=args.force)
    except ModelicaError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"{path} ({'up to date' if up_to_date and not args.force else 'built'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
