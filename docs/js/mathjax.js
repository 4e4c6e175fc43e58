// MathJax configuration for pymdownx.arithmatex (generic mode). The pages carry the LaTeX source between
// \( \) and \[ \]; MathJax, loaded at view time, typesets it. Without the network the source stays readable.
window.MathJax = {
  tex: { inlineMath: [["\\(", "\\)"]], displayMath: [["\\[", "\\]"]], processEscapes: true, processEnvironments: true },
  options: { ignoreHtmlClass: ".*|", processHtmlClass: "arithmatex" }
};
document$.subscribe(() => { if (window.MathJax && MathJax.typesetPromise) { MathJax.typesetPromise(); } });
