# The documentation site: `make docs` builds it strict into build/site (`make test` runs it).
site_name: dzarm
site_description: >-
  Adaptive H-infinity control of a two-link arm with actuator dead-zones: a Gymnasium env, the
  paper's controllers, residual RL and one evaluation harness.
docs_dir: docs
site_dir: build/site
# No repo_url: the project's public address is not settled.

theme:
  name: material
  # System fonts: the site loads nothing from other hosts (and renders offline).
  font: false
  features:
    - navigation.tabs
    - navigation.sections
    - navigation.top
    - navigation.footer
    - search.highlight
    - search.suggest
    - content.code.copy
    - toc.follow
  palette:
    - media: "(prefers-color-scheme: light)"
      scheme: default
      toggle:
        icon: material/weather-night
        name: Dark mode
    - media: "(prefers-color-scheme: dark)"
      scheme: slate
      toggle:
        icon: material/weather-sunny
        name: Light mode

# Sphinx roles in the docstrings become cross-references (scripts/mkdocs_hooks.py).
hooks:
  - scripts/mkdocs_hooks.py

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          # The import root dzarm maps onto four folders (pyproject's package-dir): griffe
          # reads them through the links `make docs` makes under build/typecheck/dzarm, as mypy.
          paths: [build/typecheck]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2

markdown_extensions:
  - admonition
  - attr_list
  - footnotes
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight:
      anchor_linenums: true
  - pymdownx.inlinehilite
  - pymdownx.superfences
  - pymdownx.snippets:
      # docs/changelog.md includes the root's CHANGELOG.md; a missing file fails the build.
      base_path: ["."]
      check_paths: true

# Under --strict every warning fails the build: a link to a missing page or anchor among them.
# Links to other sites are not checked (the build machines have no network).
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
  nav:
    omitted_files: info
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

# Generated reports stay beside the pages that link to them, outside the nav.
not_in_nav: |
  /paper/results.md
  /period/results.md
  /test-set/results.md
  /benchmark/benchmark.md
  /sweeps/**

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Tutorials:
      - Your controller: tutorials/your-controller.md
      - Your policy: tutorials/your-policy.md
      - A residual on an analytic law: tutorials/residual.md
      - Recordings in Rerun: tutorials/recordings.md
  - Benchmark:
      - The protocol: protocol.md
      - Sweeps: sweep.md
  - Model:
      - The model: model.md
      - The environment: environment.md
      - Controllers: controllers.md
      - The adaptive inverse: adaptive-inverse.md
      - Robust adaptation: robust-adaptation.md
      - Tuning: tuning.md
      - Learning vs. ADZI: learning-vs-adzi.md
  - Results: results.md
  - Reference:
      - Env ids and spaces: reference/envs.md
      - Scenarios: reference/scenarios.md
      - Command line: reference/cli.md
      - API:
          - dzarm.envs: reference/api/envs.md
          - dzarm.controllers: reference/api/controllers.md
          - dzarm.eval: reference/api/eval.md
          - dzarm.train: reference/api/train.md
      - Inputs and outputs: inputs-and-outputs.md
      - Reproducibility: reproducibility.md
      - Architecture: architecture.md
  - Performance:
      - Performance: performance.md
      - Simulator speed: speed.md
  - Changelog: changelog.md
