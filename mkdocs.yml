site_name: jaxsense
site_description: Differentiable estimation of PDE-governed fields with mobile, spatially distributed sensors, in JAX.
docs_dir: docs
strict: true

theme:
  name: material
  font: false
  features:
    - navigation.sections
    - content.code.copy
    - search.suggest

exclude_docs: |
  hooks/
  *.py

hooks:
  - docs/hooks/api.py

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: false
            separate_signature: true
            members_order: source
            heading_level: 3
            show_if_no_docstring: true
            filters: ["!^_"]
            extensions:
              - docs/hooks/griffe_program.py:ProgramFunctions

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - User guide:
      - The line: guide/line.md
      - Noise and Monte Carlo: guide/noise.md
      - Sweeps: guide/sweeps.md
      - Designs and receding horizon: guide/designs.md
      - Filters (Kalman–Bucy): guide/filters.md
      - Your own measurements: guide/data.md
      - The plane: guide/plane.md
      - The command line: guide/cli.md
      - Scaling out (devices, hosts): guide/scale-out.md
      - Extending jaxsense: guide/extending.md
  - Studies:
      - Reproduction of the paper: reproduction.md
      - Gradient-based guidance: gradient_guidance.md
      - Optimal filtering: optimal_filtering.md
      - Learning the process from data: identification.md
      - The plane: plane.md
      - The plane study: plane_study.md
  - Architecture: architecture.md
  - Benchmarks: benchmarks.md
  - Changelog: changelog.md
  - API reference:
      - Overview: api/index.md
      - jaxsense: api/jaxsense.md
      - jaxsense.plane: api/plane.md
      - jaxsense.sweep: api/sweep.md
      - jaxsense.design: api/design.md
      - jaxsense.montecarlo: api/montecarlo.md
      - jaxsense.results: api/results.md
      - jaxsense.report: api/report.md
      - jaxsense.plot: api/plot.md
