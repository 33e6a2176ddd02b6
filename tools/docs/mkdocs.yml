# MkDocs template for the ksrl site (tools/build_docs.py fills in site_name, site_url, docs_dir, site_dir, nav).
# Everything here must work without a network connection: no Google fonts, no CDN, no repository API calls.
theme:
  name: material
  font: false                # Material would load Google Fonts otherwise
  language: en
  features:
    - navigation.sections
    - navigation.top
    - navigation.footer
    - toc.follow
    - search.highlight
    - search.suggest
    - content.code.copy
  palette:
    primary: indigo
    accent: indigo
use_directory_urls: false    # stein.html, as nbdev/Quarto name the pages; works from file:// too (offline sets it too)
plugins:
  - search
  - offline                  # search from disk (file://): the index inlined as a script, the worker via iframe-worker
markdown_extensions:
  - abbr
  - admonition
  - attr_list
  - def_list
  - footnotes
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.details
  - pymdownx.highlight:
      anchor_linenums: false
  - pymdownx.inlinehilite
  - pymdownx.superfences
  - pymdownx.tasklist
extra_css:
  - css/ksrl.css
extra_javascript:
  - js/mathjax-config.js
  - assets/mathjax/tex-chtml.js
extra:
  generator: false
validation:                  # with strict mode these fail the build
  anchors: warn
  unrecognized_links: warn
  omitted_files: warn
