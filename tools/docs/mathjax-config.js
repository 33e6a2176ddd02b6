// MathJax 3 configuration for the ksrl docs. MathJax itself is bundled under assets/mathjax/ (from the npm
// registry, see tools/build_docs.py); nothing is loaded from a CDN. pymdownx.arithmatex (generic mode) wraps
// maths in <span class="arithmatex">\( .. \)</span> / <div class="arithmatex">\[ .. \]</div>; only those are typeset.
window.MathJax = {
  tex: {
    inlineMath: [["\\(", "\\)"]],
    displayMath: [["\\[", "\\]"]],
    processEscapes: true,
    processEnvironments: true,
    tags: "ams"
  },
  options: {
    ignoreHtmlClass: ".*|",
    processHtmlClass: "arithmatex|md-nav__link|md-ellipsis"   // maths in headings shows in the table of contents too
  },
  startup: {
    ready: function () {
      MathJax.startup.defaultReady();
      MathJax.startup.promise.then(function () {
        document.documentElement.setAttribute("data-mathjax", "done");   // the browser test waits for this
      });
    }
  }
};
