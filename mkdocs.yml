site_name: finger_rl
site_description: Deep-RL control of a prosthetic index finger (Rúbio et al., Robotics 2025), on Pinocchio, Gymnasium and torch
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The finger and its dynamics: finger.md
  - The environment: env.md
  - The learnable variant: learnable.md
  - Training: training.md
  - Evaluation: evaluation.md
  - The hardware reference: hardware.md
  - Replays and figures: replay.md
  - Export, C and serve: deploy.md
  - The whole hand: hand.md
  - Sweeps: sweeps.md
  - Reproducibility: reproducibility.md
  - Benchmarks and studies: benchmarks.md
  - Architecture: architecture.md
  - API: api.md

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: null
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 3
            members_order: source

validation:
  nav:
    omitted_files: info  # a page not yet in the nav is no error
  links:
    not_found: warn
    anchors: warn
