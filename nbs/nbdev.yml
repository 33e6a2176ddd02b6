project:
  output-dir: _docs

website:
  title: "ksrl"
  site-url: "/"
  description: "Posterior sampling model-based RL with a kernelized-Stein-discrepancy coreset (KSRL), as literate nbdev notebooks"
  repo-branch: main
  repo-url: ""

format-links:
  - html
  - format: commonmark
    text: Markdown
