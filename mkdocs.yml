site_name: nwmr_jax
site_description: Monte-Carlo studies of fault-tolerant trajectory tracking for wheeled mobile robots, in JAX
docs_dir: docs
exclude_docs: |
  hooks.py
# the navigation is docs/.nav.yml (mkdocs-awesome-nav): the guide pages in order, then every
# other page of docs/ by its glob, so that a page added later is listed without editing it
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
plugins:
  - search
  - awesome-nav
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2
# a link to a repository file outside docs/ (../configs/ch4.toml) works where the pages are
# read in the repository; tests/test_docs.py checks that every relative link of every page
# resolves to a file, so --strict need not fail on those (broken anchors still fail it)
validation:
  links:
    not_found: info
    anchors: warn
hooks:
  # `>>>` examples in docstrings rendered as Python sessions
  - docs/hooks.py
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
