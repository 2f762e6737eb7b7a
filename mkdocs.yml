site_name: fusionservo
site_description: Deep-learning visual servoing with early fusion
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  gen_cli.py
hooks:
  - docs/gen_cli.py
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [py]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            heading_level: 2
            members_order: source
nav:
  - Getting started: index.md
  - How-to guides:
      - Your own photograph: howto/own-photo.md
      - Your own RGB-D capture: howto/own-rgbd.md
      - Training on a GPU or several: howto/gpu.md
      - A policy on a real arm: howto/real-arm.md
  - User guide:
      - What works today: guide/features.md
      - Synthetic dataset: guide/generate.md
      - Early-fusion maps: guide/maps.md
      - Training and evaluation: guide/learning.md
      - Closed loop: guide/servo.md
      - RGB-D scenes: guide/rgbd.md
      - Demonstrations: guide/demos.md
      - Trajectory learning: guide/trajectory.md
      - Hand-eye calibration: guide/hand-eye.md
      - Gymnasium environments: guide/envs.md
  - Reference:
      - Command line: reference/cli.md
      - Python API: reference/api.md
      - Geometry: reference/geometry.md
      - On-disk formats: reference/formats.md
  - Findings:
      - Learned servoing that converges: findings/learned-servoing.md
      - Early fusion offline: findings/early-fusion-offline.md
      - Seed 001 subset: findings/seed001-subset.md
      - Closed loop with cpu-preset policies: findings/closed-loop-cpu-preset.md
      - Seed 000's label law: findings/label-law.md
      - SURF repeatability: findings/surf-repeatability.md
      - "Seed 002: poses and imitation": findings/seed002-pose-and-imitation.md
  - Guarantees: guarantees.md
  - Benchmarks: benchmarks.md
  - Layout and dependencies: layout.md
