# The documentation site: `make docs` runs the tutorials (docs/run_tutorials.py), builds
# this site with `mkdocs build --strict` into site/ and checks its links
# (tools/check_links.py). Static HTML that loads nothing from other sites: pages and
# figures open from the file system (site/index.html); the search box needs the site
# served over HTTP (e.g. `python -m http.server -d site`), as browsers run no web worker
# from file://. (Material's offline plugin would fetch a shim from a CDN on every page.)
site_name: ngf-calib
site_description: Bayesian calibration of the nonlocal granular fluidity (NGF) model, on JAX
docs_dir: docs
site_dir: site
strict: true
# Pages link to each other by file (how-to/own-data.md); the built site opens from disk.
use_directory_urls: false

theme:
  name: material
  # No web fonts: the site is read offline and from file:// (system fonts instead).
  font: false
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - navigation.footer
    - content.code.copy
    - toc.follow
  palette:
    - scheme: default
      primary: indigo
      accent: indigo

# Tutorial outputs (build/docs-tutorials) and the committed study and benchmark figures
# join the site here; tutorial scripts in docs/tutorials/ are copied as downloads.
hooks:
  - docs/hooks.py

# The build's own machinery is not part of the site (the tutorial scripts are).
exclude_docs: |
  /screenshots/
  /hooks.py
  /run_tutorials.py
  /griffe_units.py
  /api_links.py
  __pycache__/

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/griffe_units.py:UnitBrackets
              - docs/griffe_units.py:PublicSignatures
              - docs/griffe_units.py:ApiLinks
            docstring_style: google
            docstring_options:
              # Docstrings document related arguments together ("adam_steps,
              # lbfgs_steps: ..."): one entry, not an unknown parameter.
              warn_unknown_params: false
              warn_missing_types: false
              # A Returns section is one description, continued over lines.
              returns_multiple_items: false
            # The arguments carry no annotations: a list reads better than a table
            # with an empty type column.
            docstring_section_style: list
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_signature_annotations: false
            separate_signature: true
            merge_init_into_class: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight:
      anchor_linenums: false
      # A class per language (language-python, language-text): the site's styles mark
      # the text blocks, which hold what the code above printed, as output.
      pygments_lang_class: true
  - pymdownx.inlinehilite
  # Math: $...$ inline and $$...$$ display, typeset in the browser by KaTeX, which the
  # site carries itself (docs/assets/katex/: nothing is fetched from other sites).
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.snippets:
      # Paths from the repository root: tutorial sections, their recorded outputs and
      # committed result tables. A missing file is an error, not an empty block.
      base_path: ["."]
      check_paths: true

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Gallery: gallery.md
  - The model: model.md
  # New scenes and guides join these sections (see docs/how-to/index.md).
  - How-to guides:
      - how-to/index.md
      - Solve the forward model: how-to/forward.md
      - Calibrate your own velocity profile: how-to/own-data.md
      - Joint experiments and identifiability: how-to/joint.md
      - Transient data: how-to/transient.md
      - Choose a model: how-to/choose-model.md
      - Noise, slip and wall conditions: how-to/noise-slip-walls.md
      - Read the diagnostics: how-to/diagnostics.md
      - The PINN route: how-to/pinn.md
      - Real particle data: how-to/particle-data.md
      - The Couette cell: how-to/couette.md
      - The inclined plane and H_stop: how-to/incline.md
      - Choose the next experiment: how-to/design.md
      - "Many fits: batches, Dask, SBC": how-to/many-fits.md
      - The command line: how-to/command-line.md
      - Speed and compilation: how-to/speed.md
  - FAQ: faq.md
  - Reference:
      - reference/index.md
      - "API: scenes and materials": reference/api/scenes.md
      - "API: forward solves": reference/api/solve.md
      - "API: data, noise and slip": reference/api/data.md
      - "API: calibration": reference/api/fit.md
      - "API: experiment design": reference/api/design.md
      - "API: PINN": reference/api/pinn.md
      - "API: particle data": reference/api/dem.md
      - How it solves: reference/numerics.md
      - Verification: reference/verification.md
      - Code layout: reference/layout.md
  - Benchmarks: benchmarks.md
  - Studies:
      - studies/index.md
      - Result tables: studies/tables.md
  - Changelog: changelog.md

# KaTeX 0.19.1 (MIT, docs/assets/katex/LICENSE) and the site's own styles.
extra_css:
  - assets/katex/katex.min.css
  - stylesheets/extra.css

extra_javascript:
  - assets/katex/katex.min.js
  - assets/katex/contrib/auto-render.min.js
  - assets/katex-init.js
