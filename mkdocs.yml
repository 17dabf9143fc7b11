# The documentation site: plain Markdown under docs/, the default theme, nothing fetched from
# the network at build time (maths is written as code spans, no MathJax; no syntax highlighter
# from a CDN). Built by CI with `mkdocs build --strict`, so a broken link fails the build.
site_name: mhe_drive
site_description: Optimization-based state estimation for PMSM drives
docs_dir: docs
strict: true
theme:
  name: mkdocs
  highlightjs: false
  navigation_depth: 3
nav:
  - Home: index.md
  - Conventions: conventions.md
  - Models: models.md
  - Estimators: estimators.md
  - QP layer: qp.md
  - Papers: papers.md
  - Defaults: defaults.md
  - C export: export.md
  - Notes:
      - notes/index.md
      - notes/drive.md
      - notes/mhe.md
      - notes/virtual-flux.md
      - notes/direct.md
      - notes/solvers.md
      - notes/paper000.md
      - notes/paper001.md
      - notes/paper002.md
      - notes/generalization.md
  - API:
      - api/index.md
      - api/mhe_drive.md
      - api/estimators.md
      - api/logs.md
      - api/simulate.md
      - api/drive.md
      - api/experiments.md
      - api/solvers.md
# The API pages render the numpy-style docstrings of the modules they name (mkdocstrings,
# read statically by griffe: nothing is imported, nothing compiled). A docstring the parser
# cannot read is a warning, so a strict build fails on it.
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            docstring_section_style: table
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: true
            separate_signature: true
            heading_level: 2
