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
