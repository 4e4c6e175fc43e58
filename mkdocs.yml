site_name: HRC-AUV companion computer
site_description: Model-aided navigation with sea-current estimation for a small torpedo AUV
docs_dir: docs
# plain .html links, so that out/site opens from the disk (file://) as well as from a server
use_directory_urls: false
exclude_docs: |
  *.py
hooks:
  - docs/hooks.py
strict: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/hooks.py:DropOutsideRefs
            docstring_style: null
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.superfences
  - pymdownx.highlight
extra_javascript:
  - js/mathjax.js
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Commands: commands.md
  - The app:
      - The app: app.md
      - Ground-station face: ground-station.md
      - Flying it: flying.md
      - Path following: path-following.md
      - SITL and faults: sitl.md
      - On the vehicle: vehicle.md
      - Sensors and drivers: drivers.md
  - Runs afterwards:
      - Replay, report, live view: replay.md
      - Your own sea-trial data: sea-trial-data.md
      - Evaluation and campaigns: campaigns.md
      - Soak and fuzz: soak-fuzz.md
  - Mathematics: mathematics.md
  - Figures as measured: figures.md
  - Design notes and experiments: notes.md
  - Statistical tests: statistical-tests.md
  - Architecture: architecture.md
  - Contributing: contributing.md
  - API:
      - api/index.md
      - Navigation: api/nav.md
      - Drivers: api/drivers.md
      - Simulation: api/sim.md
      - Tool libraries: api/tools.md
