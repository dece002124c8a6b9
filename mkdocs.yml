# The documentation site: `make docs` (mkdocs build --strict, also a step of .ci/run) and `make docs-serve`.
# The pages are docs/*.md, the API reference docs/api/*.md (mkdocstrings: one ::: directive per module of
# src/tcp, rendered from the numpydoc docstrings); tests/test_docs.py checks the links, the examples and that
# every module has its directive, without MkDocs.
site_name: tcp — traversability cost prediction
site_description: Traversability cost from camera images, learned from the robot's own accelerometer
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - toc.follow
    - search.highlight
    - content.code.copy

# every internal link and anchor must resolve, and every page of docs/ be in the navigation
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            # the docstrings' Sphinx roles (:class:`x`) as links to the reference, or as code where x is not in it
            extensions:
              - scripts/griffe_sphinx_roles.py:SphinxRoles
            # every public name of a module, documented or not; a private one (_name) never
            show_if_no_docstring: true
            filters: ["!^_"]
            members_order: source
            heading_level: 2
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The method: method.md
  - Experiments and sweeps: experiments.md
  - Comparing models: comparisons.md
  - Speed as an input: speed.md
  - Data: data.md
  - Prediction: prediction.md
  - The ROS 1 node: ros.md
  - Learning while driving: learning.md
  - Writing a plugin: plugins.md
  - Reliability: reliability.md
  - Benchmarks: benchmarks.md
  - Testing: testing.md
  - Architecture: architecture.md
  - Decisions: decisions.md
  - API reference:
      - api/index.md
      - tcp: api/tcp.md
      - tcp.core: api/core.md
      - tcp.robot: api/robot.md
      - tcp.gp: api/gp.md
      - tcp.stages: api/stages.md
      - tcp.testing: api/testing.md
      - tcp.data: api/data.md
      - tcp.sim: api/sim.md
      - tcp.model: api/model.md
      - tcp.online: api/online.md
      - tcp.reporting: api/reporting.md
      - tcp.ros: api/ros.md
      - tcp.experiment: api/experiment.md
      - tcp.search: api/search.md
      - tcp.cli: api/cli.md
      - hydra_plugins.tcp_launcher: api/launcher.md
      - hydra_plugins.tcp_sweeper: api/sweeper.md
