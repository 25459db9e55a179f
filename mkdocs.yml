site_name: jaxlagrange
site_description: Differentiable Lagrangian mechanics in JAX
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.suggest
  palette:
    - scheme: default
      toggle: {icon: material/brightness-7, name: Dark mode}
    - scheme: slate
      toggle: {icon: material/brightness-4, name: Light mode}

# docs/_hooks holds build code, not pages
exclude_docs: |
  _hooks/

hooks:
  - docs/_hooks/hooks.py

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences:
      custom_fences:
        - name: mermaid
          class: mermaid
          format: !!python/name:pymdownx.superfences.fence_code_format

plugins:
  - search
  - autorefs
  - mkdocs-jupyter:
      execute: false  # the notebooks are stored executed, and tests/test_notebooks.py runs them
      include: ["notebooks/*.ipynb"]
      include_source: true
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/_hooks/griffe_systems.py:SystemsSubpackage
            docstring_style: google
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            show_if_no_docstring: true
            show_bases: false
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: false
            heading_level: 3

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts:
      - "The Lagrangian L(q, q̇, t)": concepts/lagrangian.md
      - Problems and routes: concepts/problems.md
      - Constraints and multipliers: concepts/constraints.md
      - Robots: concepts/robots.md
      - Integrators: concepts/integrators.md
      - Failure status: concepts/failures.md
      - Fitting: concepts/fitting.md
      - Events and impacts: concepts/events.md
      - Devices: concepts/devices.md
      - Inputs, outputs and models: concepts/inputs-outputs.md
      - Architecture: concepts/architecture.md
  - API reference:
      - Dynamics: api/dynamics.md
      - Constraints: api/constraints.md
      - Systems and the catalog: api/systems.md
      - Simulation: api/simulation.md
      - Fitting: api/fitting.md
      - Analysis: api/analysis.md
      - Hamiltonian side: api/hamiltonian.md
      - Neural Lagrangians: api/neural.md
      - Multibody: api/multibody.md
      - I/O and plots: api/io-plots.md
      - Command line: api/cli.md
  - Notebooks:
      - Quick start: notebooks/01_quickstart.ipynb
      - The seed's examples: notebooks/02_seed_examples.ipynb
      - Constraints: notebooks/03_constraints.ipynb
      - Chaos map from a sweep: notebooks/04_chaos_sweep.ipynb
      - System identification: notebooks/05_system_identification.ipynb
      - Neural Lagrangians: notebooks/06_neural_lagrangian.ipynb
      - Analysis: notebooks/07_analysis.ipynb
      - Robots, a UR5 from its URDF: notebooks/08_robots.ipynb
      - Controls, swing-up and LQR: notebooks/09_controls.ipynb
      - Poincaré sections and bifurcations: notebooks/10_poincare_bifurcation.ipynb
      - Impacts, restitution and walking: notebooks/11_impacts.ipynb
  - Performance: performance.md
