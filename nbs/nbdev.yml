project:
  output-dir: _docs

website:
  title: "ksrl"
  site-url: "https://ksrl-dev.github.io/ksrl"
  description: "Posterior sampling model-based RL with a kernelized-Stein-discrepancy coreset (KSRL), as literate nbdev notebooks"
  repo-branch: main
  repo-url: "https://github.com/ksrl-dev/ksrl"

format-links:
  - html
  - format: commonmark
    text: Markdown
