// Opened from disk (file://), the browser will not let the search worker load its index: say so where search is, and
// how to serve the site instead. Served over http (python3 -m http.server -d docs 8000), nothing changes.
document.addEventListener("DOMContentLoaded", function () {
  if (location.protocol !== "file:") return;
  var input = document.querySelector("input.md-search__input");
  if (input) input.placeholder = "Search: serve the site (see the note)";
  var note = document.createElement("div");
  note.className = "admonition note ksrl-file-note";
  note.innerHTML = '<p class="admonition-title">Opened from disk</p><p>Pages, maths and figures work from disk, but ' +
    'search needs the site served: run <code>python3 -m http.server -d docs 8000</code> in the repository and open ' +
    '<a href="http://localhost:8000/index.html">http://localhost:8000/index.html</a>.</p>';
  var inner = document.querySelector(".md-content__inner");
  if (inner) inner.insertBefore(note, inner.firstChild);
});
