# The documentation site: `mkdocs build --strict` (CI and tests/test_docs.py build it; `mkdocs serve` to read it).
# Command pages and the configuration reference are generated from the code by docs/hooks.py.
site_name: cacto
site_description: CACTO-SL — actor-critic reinforcement learning guided by trajectory optimization
docs_dir: docs
site_dir: site
strict: true
hooks:
  - docs/hooks.py
exclude_docs: |
  /hooks.py
  /figures/*/summary.md

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.suggest

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      # paths relative to the repository root, so the tutorial shows the files the tests run
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            show_source: false
            show_root_heading: true
            members_order: source
            docstring_style: google
            show_signature_annotations: true
            separate_signature: true

# Broken links and anchors are warnings, which --strict turns into failures.
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Installing: installing.md
  - Commands:
      - commands/index.md
      - cacto systems: commands/systems.md
      - cacto train: commands/train.md
      - cacto evaluate: commands/evaluate.md
      - cacto grid-eval: commands/grid-eval.md
      - cacto study: commands/study.md
      - cacto export: commands/export.md
      - cacto solve: commands/solve.md
      - cacto config: commands/config.md
      - cacto configs: commands/configs.md
      # New commands (e.g. configs, animate, simulate, runs) go here; until they have a page of their
      # own, docs/hooks.py generates one from their --help.
  - Configuration: configuration.md
  - Training options: training.md
  - Robust TO: robust-to.md
  - Robots from URDF: robots.md
  - Writing a plugin: plugins.md
  - Running on a cluster: cluster.md
  - Executors: executors.md
  - Reliability: reliability.md
  - Experiment tracking: tracking.md
  - Animated rollouts: animate.md
  - Closed-loop simulation: simulate.md
  # Pages of other features go here as they land: run-directories.md.
  - Studies and the paper: studies.md
  - Results: results.md
  - Performance: performance.md
  - Architecture: architecture.md
  - Plugin API reference: api.md
  - Development: development.md
  - Changelog: changelog.md
