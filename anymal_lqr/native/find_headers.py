"""Print the include directories of the Pinocchio/Boost (pin wheel), proxsuite and Eigen (cmeel-eigen wheel) headers,
separated by ';' for CMake: each is a cmeel.prefix/include on sys.path (the build environment's too)."""

import sys
from pathlib import Path

found: dict[str, Path] = {}
for entry in sys.path:
    include = Path(entry) / "cmeel.prefix" / "include"
    for name, marker in (("pinocchio", include / "pinocchio" / "multibody.hpp"),
                         ("boost", include / "boost" / "variant.hpp"),
                         ("proxsuite", include / "proxsuite" / "proxqp" / "dense" / "dense.hpp"),
                         ("eigen", include / "eigen3" / "Eigen" / "Core")):
        if name not in found and marker.exists():
            found[name] = include / "eigen3" if name == "eigen" else include
missing = {"pinocchio", "boost", "proxsuite", "eigen"} - found.keys()
if missing:
    sys.exit(f"missing headers: {sorted(missing)} (sys.path: {sys.path})")
print(";".join(dict.fromkeys(str(p) for p in found.values())))
