site_name: robustdrl
site_description: Robust reinforcement learning through a distributional risk-averse objective (mean − α·std of learned return quantiles)
docs_dir: docs
strict: true

# With strict: a broken link, a missing anchor or a page left out of the nav fails the build.
validation:
  omitted_files: warn
  not_found: warn
  anchors: warn

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
  palette:
    scheme: default

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

extra_javascript:
  - javascripts/mathjax.js
  - https://unpkg.com/mathjax@3/es5/tex-mml-chtml.js

hooks:
  - scripts/mkdocs_hooks.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            heading_level: 2

nav:
  - Home: index.md
  - User guide: usage.md
  - Design: design.md
  - Theory (the χ² bound): theory.md
  - Hyperparameters: hyperparameters.md
  - Add an algorithm: adding_an_algorithm.md
  - Results:
      - CartPole: results/cartpole.md
      - Acrobot: results/acrobot.md
      - CartPole risk measures: results/cartpole_measures.md
      - Acrobot risk measures: results/acrobot_measures.md
      - Hopper: results/hopper.md
      - Walker2d: results/walker2d.md
      - HalfCheetah: results/halfcheetah.md
      - Uncertainty sets: results/uncertainty_sets.md
      - "The field's protocol": results/field_protocol.md
      - "InvertedPendulum-2: the budget": results/invertedpendulum.md
      - "Perturbed actions and observations": results/perturbations.md
      - "Uncertainty sets: worst cases": results/uncertainty_sets/worst_cases.md
      - CartPole report: results/cartpole_report.md
      - Acrobot report: results/acrobot_report.md
      - CartPole risk-measures report: results/cartpole_measures_report.md
      - Acrobot risk-measures report: results/acrobot_measures_report.md
      - Hopper report: results/hopper_report.md
      - Walker2d report: results/walker2d_report.md
      - HalfCheetah report: results/halfcheetah_report.md
      - Pendulum report: results/pendulum_report.md
  - Pretrained models: pretrained.md
  - Benchmarks: benchmarks.md
  - API reference:
      - robustdrl: api/robustdrl.md
      - agents: api/agents.md
      - evaluation: api/evaluation.md
      - perturb: api/perturb.md
      - protocol: api/protocol.md
      - envs: api/envs.md
      - experiments: api/experiments.md
      - fastpath: api/fastpath.md
      - risk: api/risk.md
      - randomize: api/randomize.md
      - checkpoint: api/checkpoint.md
      - signals: api/signals.md
      - report: api/report.md
      - the rest: api/internals.md
