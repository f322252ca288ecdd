site_name: torchrl-stl
site_description: A TorchRL component library for planning Signal Temporal Logic tasks in a value function space
docs_dir: docs
site_dir: build/site
strict: true
validation:
  anchors: warn            # a link to a heading that is gone fails the build too
exclude_docs: |
  hooks/
  # the fragments tools/results.py makes RESULTS.md of, and the battery's tables
  results/**/*.md

hooks:
  - docs/hooks/pages.py

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

nav:
  - Home: index.md
  - Guides:
      - "Tutorial: bring your own environment": byo-env.md
      - STL semantics: stl-semantics.md
      - ZoneEnv: zones-env.md
      - ManiSkill3 notes: maniskill-notes.md
      - LTL2Action baseline: ltl2action.md
      - DeepLTL baseline: deepltl.md
      - Mutation testing: mutation.md
  - Results: RESULTS.md
  - API reference:
      - torchrl_stl.stl: api/stl.md
      - torchrl_stl.envs: api/envs.md
      - torchrl_stl.modules: api/modules.md
      - torchrl_stl.modules.planners: api/planners.md
      - torchrl_stl.transforms: api/transforms.md
      - torchrl_stl.objectives: api/objectives.md
      - torchrl_stl.setup: api/setup.md
      - torchrl_stl.recipes: api/recipes.md
      - torchrl_stl.ltl: api/ltl.md
      - torchrl_stl.data: api/data.md
      - torchrl_stl.runs: api/runs.md
      - torchrl_stl.baselines: api/baselines.md
      - torchrl_stl.metrics: api/metrics.md
      - torchrl_stl.execute: api/execute.md
      - torchrl_stl.viz: api/viz.md
      - torchrl_stl.configs: api/configs.md
      - torchrl_stl.errors: api/errors.md

markdown_extensions:
  - admonition
  - attr_list
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.inlinehilite

plugins:
  - search
  - include-markdown
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            filters: public
            show_source: false
            show_if_no_docstring: true
            show_root_heading: true
            show_root_full_path: true
            heading_level: 1
            members_order: source
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: true
            docstring_options:
              warn_missing_types: false
            extensions:
              - docs/hooks/griffe_docstrings.py:SphinxDocstrings:
                  packages: [torchrl_stl]
                  # references to objects that do not exist (yet): code, no link, until the docstring is fixed
                  known_broken: {}
