site_name: flexjoint-cosim
site_description: >-
  FMI 2.0 co-simulation of a flexible-joint robot under composite adaptive neural-network control
  (Yao, Xie & Ye)
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      toggle:
        icon: material/brightness-7
        name: dark mode
    - scheme: slate
      toggle:
        icon: material/brightness-4
        name: light mode

# the hook is code, not a page; its bytecode neither
exclude_docs: |
  hooks/

hooks:
  - docs/hooks/cli_reference.py
  - docs/hooks/rst_roles.py

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            heading_level: 3

validation:
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn

nav:
  - Home: index.md
  - User guide:
      - Install, demo and tests: guide/install.md
      - Scenarios and controllers: guide/running.md
      - Parameters (--set): guide/parameters.md
      - Your own reference (--reference): guide/references.md
      - Robots (--robot): guide/robots.md
      - Sweeps: guide/sweeps.md
      - Learning and long runs: guide/learning.md
      - From Python: guide/python.md
      - The FMUs in other hosts: guide/hosts.md
      - Checking FMUs: guide/checking.md
      - FMI 3.0 FMUs: guide/fmi3.md
      - Give an FMU to someone else (--portable): guide/portable.md
  - The model:
      - Specification: model.md
      - The FMUs: model/fmus.md
      - Code layout: model/layout.md
  - Studies and results:
      - Results: results.md
      - The paper's claims: studies/claims.md
      - Learning (ablation): studies/learning.md
      - Adaptation that stays bounded: studies/longrun.md
      - The frontier: studies/frontier.md
      - The gains study: studies/gains.md
      - Bursts: studies/bursts.md
      - Sweeps: studies/sweeps.md
      - Robots: studies/robots.md
      - Speed: studies/speed.md
      - Study data:
          - "Gains study: ranking": study/gains/best.md
          - "Held-out seeds: ranking": study/heldout/best.md
          - "Corrective network: ranking": study/corrective/best.md
          - "Bursts: ranking": study/bursts/best.md
          - "Claim 4: ranking": study/claim4/best.md
          - "Long run: ranking": study/longrun/ranking.md
          - "Long run: members": study/longrun/members.md
          - "Long run: held out": study/longrun/heldout.md
          - "Long run: the claims' plants": study/longrun/claims.md
          - "50 periods: ablation": study/longrun/nominal50/ablation.md
          - "50 periods: every period": study/longrun/nominal50/learning.md
          - "Faster reference: ablation": study/longrun/faster40/ablation.md
          - "Faster reference: every period": study/longrun/faster40/learning.md
          - "10 periods, previous presets: ablation": study/ablation/ablation.md
          - "10 periods, previous presets: every period": study/ablation/learning.md
  - Reference:
      - Command line: reference/cli.md
      - Python API: reference/api.md
