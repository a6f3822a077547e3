# The documentation site: `pip install -e ".[docs]" && mkdocs build --strict` writes it to
# site/ (git-ignored); `mkdocs serve` serves it while you edit. CI builds it with warnings
# as errors (.ci/run). The API pages (docs/api/) are generated from the docstrings by
# mkdocstrings' Python handler, which reads the source statically (griffe): building the
# site imports neither slipjax nor JAX.
site_name: slipjax
site_description: Batched, differentiable SLIP runners under Hybrid Feedback Control (Han et al. 2014), in JAX
docs_dir: docs
site_dir: site
theme:
  name: readthedocs
  navigation_depth: 3

nav:
  - Home: index.md
  - The model: model.md
  - Reproducing the paper: paper.md
  - The command line: commands.md
  - Analyses:
      - Sweeps and maps: sweeps.md
      - Gradients and tuning: gradients.md
      - Floquet and gait sensitivity: stability.md
      - Step tolerance: step-tolerance.md
      - Viability: viability.md
      - MFPT and survival tuning: mfpt.md
  - How it works:
      - Numerics: numerics.md
      - Scaling out: scaling.md
      - Performance: performance.md
      - Architecture: architecture.md
  - API reference:
      - api/index.md
      - Parameters, records, terrain: api/model.md
      - Physics and integration: api/physics.md
      - Engine: api/engine.md
      - Sweeps: api/sweep.md
      - Gradients and tuning: api/gradients.md
      - Stability: api/stability.md
      - Step tolerance: api/robustness.md
      - Viability: api/viability.md
      - MFPT and survival: api/mfpt.md
      - Results: api/results.md
      - Figures: api/plot.md
      - Command line: api/cli.md

# docs/make_figures.py is a script beside the pages, not a page
exclude_docs: |
  *.py

validation:
  nav:
    omitted_files: warn   # every page is in the nav
  links:
    anchors: warn         # a link to a missing heading fails the strict build

markdown_extensions:
  - toc:
      permalink: true
  - admonition

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/griffe_rst.py:RestToMarkdown   # the docstrings' reST roles and tables
            docstring_style: google
            docstring_options:
              # types are in the signatures where they are annotated and in the prose
              # (units, shapes) where they are not
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: true
            separate_signature: true
