// Typeset the math that pymdownx.arithmatex (generic mode) leaves in the pages:
// \( ... \) inline and \[ ... \] display, inside elements of class "arithmatex".
// KaTeX and its fonts are served from the site itself (assets/katex/), so the pages
// load nothing from other sites and work from file://.
(function () {
  function typeset() {
    var elements = document.querySelectorAll(".arithmatex");
    for (var i = 0; i < elements.length; i++) {
      renderMathInElement(elements[i], {
        delimiters: [
          { left: "\\(", right: "\\)", display: false },
          { left: "\\[", right: "\\]", display: true }
        ],
        throwOnError: false
      });
    }
  }
  if (document.readyState === "loading") {
    document.addEventListener("DOMContentLoaded", typeset);
  } else {
    typeset();
  }
})();
