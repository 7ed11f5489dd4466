site_name: ssmr-codegen
site_description: Derived, machine-checked, compiled control of a skid-steer mobile robot
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
    - search.suggest
# docs/hooks.py renders the generated pages: the derivation reports and verdicts (from
# derivations/), the command reference (from each command's --help) and the performance
# tables (from docs/bench.json); none of their figures is typed by hand.
hooks:
  - docs/hooks.py
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            members_order: source
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite
exclude_docs: |
  bench.json
  physics.json
  hooks.py
  figures/README.md
validation:
  omitted_files: info
  absolute_links: info
  unrecognized_links: warn
# To add a page: write docs/<topic>.md (or docs/<section>/<topic>.md) and add one line to
# the section it belongs to below. A page not listed still builds (mkdocs notes it).
nav:
  - Home: index.md
  - Install: install.md
  - Tutorials:
      - Reproduce the paper: tutorials/reproduce.md
      - Check a claim: tutorials/check-a-claim.md
      - Your own robot: tutorials/own-robot.md
      - Your own trajectory: trajectory.md
      - Real-robot conditions: real_robot.md
      - Compare control laws: tutorials/compare.md
      - Control laws, the drive train: controllers.md
      - Monte Carlo studies: tutorials/montecarlo.md
      - Tune gains, a fair comparison: tuning.md
      - Firmware: tutorials/firmware.md
      - FMU export: tutorials/fmu.md
  - Reference:
      - Python API: reference/api.md
      - Commands: reference/commands.md
      - Scenario files: reference/scenarios.md
      - Generated C: reference/generated-c.md
      - Output folders and safety: output-safety.md
  - Design:
      - What the derivation found: design/derivation.md
      - Model derivation: design/model.md
      - Control derivation: design/control.md
      - Verdicts: design/verdicts.md
      - The corrected design: side_by_side.md
      - The Lyapunov verdict: verdicts.md
      - Contact physics, the slip plant: slip-plant.md
      - Contact physics, MuJoCo: mujoco.md
      - Every law on three plants: physics.md
      - The robust kinematic loop: robust.md
      - Architecture: design/architecture.md
      - Study throughput, C batch and lanes: batch.md
  - Performance: performance.md
