site_name: hgp-ppl
site_description: >-
  3D human pose estimation with the hierarchical GP-LVM, as a generative program
  that samplers plug into.
docs_dir: docs
site_dir: site  # git-ignored
strict: true
# docs/hooks/ holds build code (a Griffe extension and an MkDocs hook), not pages.
exclude_docs: |
  hooks/

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      toggle:
        icon: material/brightness-7
        name: Dark mode
    - scheme: slate
      toggle:
        icon: material/brightness-4
        name: Light mode

# Every broken link or anchor, and every page left out of the nav, is a warning,
# so `mkdocs build --strict` fails on it.
validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - footnotes
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences

# Pages are written as GitHub renders them; the hook gives Python-Markdown their lists as GitHub reads them.
hooks:
  - docs/hooks/markdown_compat.py

plugins:
  - search
  # ```python exec="on"``` blocks run at build time; every other code block is only shown.
  - markdown-exec
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            extensions:
              - docs/hooks/markdown_compat.py  # reST roles, lists and literal blocks in docstrings
            filters: ["!^_"]
            show_if_no_docstring: true
            members_order: source
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            show_submodules: false
            show_signature_annotations: true
            separate_signature: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            merge_init_into_class: true
            heading_level: 2

nav:
  - Home: index.md
  - Tutorials (executed):
      - Quickstart: tutorials/quickstart.md
      - Your own hierarchy: tutorials/custom-hierarchy.md
      - "Write your own sampler": tutorial-write-your-own-sampler.md
      - "Comparing samplers: the APF and emcee": tutorial-apf-vs-emcee.md
      - From 2D keypoints to a BVH file: tutorial-keypoints-to-bvh.md
      - Reading results in ArviZ: tutorials/arviz.md
  - Getting started:
      - Skeletons, poses and markers: skeletons.md
      - The H-GPLVM and its generative API: model.md
      - The command line: command-line.md
      - Sparse nodes and many activities: sparse-gp.md
      - Architecture: architecture.md
  - Reproducing the paper:
      - §5.1 Novel poses from 3D mocap: reproduce-novel-pose.md
      - §5.2 Walking whilst waving, in 2D: combined-pose.md
      - §5.3 Occluded right arm, in 2D: occlusion.md
      - §6 Basis activities: basis-activities.md
  - Inference and samplers:
      - Annealed particle filter with back-off: samplers/apf.md
      - emcee: samplers/emcee.md
      - Adaptive tempered SMC: samplers/smc.md
      - NUTS and MALA: samplers/gradient.md
      - Backed-off targets: backed-off.md
      - Refinement: refinement.md
      - Comparing samplers: compare.md
  - Keypoints, cameras and BVH:
      - 2D keypoints, cameras and 3D errors: keypoints.md
      - From 2D keypoints to a BVH file: from-keypoints.md
  - Performance:
      - Where a run's seconds go: performance.md
      - GPUs: gpus.md
  - API reference:
      - api/index.md
      - Data and skeletons: api/data.md
      - The model and training: api/model.md
      - Observation models and cameras: api/observation.md
      - Samplers: api/samplers.md
      - Estimation and refinement: api/estimation.md
      - Metrics and outputs: api/outputs.md
      - Experiments: api/experiments.md
