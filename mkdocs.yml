site_name: jilqr
site_description: Differentiable iLQR trajectory optimization and MPC in JAX
docs_dir: docs
site_dir: site
# The site is built from the working tree; `make docs` runs `mkdocs build --strict`, so a
# warning (a broken link, an unknown anchor, a docstring that does not parse) fails it.
strict: true
use_directory_urls: false

exclude_docs: |
  /_hooks/

# Files outside docs/ that the site serves under their repository paths (benchmarks/studies/,
# notebooks/, benchmarks/RESULTS.md, benchmarks/results/, CHANGELOG.md); links written
# relative to the page's file in the repository are mapped onto them.
hooks:
  - docs/_hooks/mounts.py
  # pages with `execute: true` in their front matter run their Python blocks at build time
  - docs/_hooks/execute.py

validation:
  nav:
    omitted_files: info
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

watch:
  - jilqr
  - benchmarks/studies
  - notebooks
  - benchmarks/RESULTS.md
  - README.md

theme:
  name: material
  features:
    - navigation.tabs
    - navigation.sections
    - navigation.top
    - navigation.footer
    - navigation.indexes
    - toc.follow
    - search.highlight
    - content.code.copy
  palette:
    - media: "(prefers-color-scheme: light)"
      scheme: default
      primary: indigo
      toggle:
        icon: material/brightness-7
        name: Dark mode
    - media: "(prefers-color-scheme: dark)"
      scheme: slate
      primary: indigo
      toggle:
        icon: material/brightness-4
        name: Light mode

markdown_extensions:
  - abbr
  - admonition
  - attr_list
  - def_list
  - footnotes
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.details
  - pymdownx.highlight:
      anchor_linenums: true
  - pymdownx.inlinehilite
  - pymdownx.superfences
  - pymdownx.tabbed:
      alternate_style: true

extra_javascript:
  - javascripts/mathjax.js
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js

plugins:
  - search
  - autorefs
  - mkdocs-jupyter:
      # The notebooks are shown with the outputs they were committed with, never re-executed.
      execute: false
      include: ["*.ipynb"]
      include_source: true
      ignore_h1_titles: true
      cache: false
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            # Prose docstrings (no Args:/Returns: sections) render as written; a section that
            # does not parse is shown as text instead of failing the strict build.
            docstring_options:
              ignore_init_summary: true
              trim_doctest_flags: true
              warn_unknown_params: false
              warn_missing_types: false
            docstring_section_style: table
            merge_init_into_class: true
            show_root_heading: true
            show_root_full_path: true
            show_root_members_full_path: false
            show_object_full_path: false
            show_source: false
            show_signature: true
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: false
            show_bases: true
            show_if_no_docstring: true
            members_order: source
            filters: ["!^_"]
            heading_level: 3
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            summary: false

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - User guide:
      - guide/index.md
      - Problems and systems: guide/problems.md
      - Example systems: systems.md
      - Options, status and errors: guide/options.md
      - Input limits: guide/input-limits.md
      - Constraints: constraints.md
      - Second order: guide/second-order.md
      - Gradients: guide/gradients.md
      - MPC and warm starts: guide/mpc.md
      - Multiple shooting: guide/shooting.md
      - Model correction: guide/model-correction.md
      - Sweeps: guide/sweeps.md
      - Time-varying problems: guide/time-varying.md
      - State manifolds: guide/manifolds.md
      - Your robot: guide/your-robot.md
      - MuJoCo models: guide/mujoco.md
      - The command line: guide/cli.md
  - Examples:
      - examples.md
      - The paper's figures: notebooks/paper_reproduction.ipynb
      - Your own system: notebooks/custom_system.ipynb
      - Differentiable MPC: notebooks/differentiable_mpc.ipynb
      - Constraints: notebooks/constraints.ipynb
      - MuJoCo models: notebooks/mujoco.ipynb
  - API reference:
      - api/index.md
      - jilqr: api/jilqr.md
      - jilqr.mpc: api/mpc.md
      - jilqr.sweep: api/sweep.md
      - jilqr.parts: api/parts.md
      - jilqr.systems: api/systems.md
      - jilqr.costs: api/costs.md
      - jilqr.integrators: api/integrators.md
      - jilqr.plot: api/plot.md
      - jilqr.manifolds: api/manifolds.md
      - jilqr.mujoco: api/mujoco.md
  - Paper reproduction: reproduction.md
  - Benchmarks:
      - Speed and throughput: benchmarks/RESULTS.md
      - Studies: benchmarks/studies/README.md
      - Noise sweeps: noise-sweeps.md
      - Torque limits: limits.md
      - A wrong model: robustness.md
  - Design: design.md
  - Changelog: CHANGELOG.md

# Result pages of the studies (summary.md, report.md) are linked from the study pages.
not_in_nav: |
  /benchmarks/studies/results/**
