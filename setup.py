"""Packaging hook: the wheel carries the generated C as package data.

``generated/`` (and the C harness) live at the top of the source tree, where ``make generate``
writes them and the golden test reads them. A wheel (built from the tree or from the sdist,
whose MANIFEST.in includes them) gets a copy in ``ssmr_codegen/_generated/``, where
``ssmr_codegen.paths`` finds them once installed. Editable installs read the tree itself.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent


class build_py_with_generated(build_py):  # noqa: N801 - setuptools command naming
    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return
        generated = HERE / "generated"
        sources = sorted(generated.glob("*.c")) + sorted(generated.glob("*.h"))
        if not sources:
            raise SystemExit("generated/ holds no C: run `make generate` before building a wheel")
        target = Path(self.build_lib) / "ssmr_codegen" / "_generated"
        (target / "harness").mkdir(parents=True, exist_ok=True)
        for src in sources:
            shutil.copy2(src, target / src.name)
        for src in sorted((HERE / "harness").glob("*.c")):
            shutil.copy2(src, target / "harness" / src.name)


setup(cmdclass={"build_py": build_py_with_generated})
