site_name: gpcbf-gym
site_description: A GP-HOCBF safety filter for robot arms with a wrong dynamics model, and Gymnasium environments to test it in.
docs_dir: docs
site_dir: site
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            heading_level: 3
            members_order: source
            merge_init_into_class: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts: concepts.md
  - How-to guides:
      - Environments: guide/environments.md
      - Other arms: arms.md
      - Shapes and constraints: shapes.md
      - A second plant (MuJoCo, friction, sensing): plants.md
      - The baseline: guide/baseline.md
      - The filter and info["safety"]: guide/filter.md
      - Learning the model error: guide/learning.md
      - Evaluation and scenario files: guide/evaluation.md
      - Sweeps on Ray: guide/sweeps.md
      - RL agents behind the filter: guide/rl.md
  - API reference: api.md
  - Results:
      - Results: results.md
      - Random scenarios: guide/random-scenarios.md
      - Speed: guide/speed.md
      - The demo's table: results/results.md
  - Known limitations: guide/limitations.md
  - Design decisions: design-decisions.md
  - Lab record:
      - Speed record: speed.md
      - Safe exploration record: safe_exploration.md
