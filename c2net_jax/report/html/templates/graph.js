
document.querySelectorAll('svg.causal-graph').forEach(function (svg) {
  var edges = svg.querySelectorAll('.edge');
  svg.querySelectorAll('.node').forEach(function (node) {
    var name = node.getAttribute('data-name');
    node.addEventListener('mouseenter', function () {
      edges.forEach(function (e) {
        if (e.getAttribute('data-source') === name || e.getAttribute('data-target') === name) {
          e.classList.add('hl');
        }
      });
      svg.classList.add('focus');
    });
    node.addEventListener('mouseleave', function () {
      edges.forEach(function (e) { e.classList.remove('hl'); });
      svg.classList.remove('focus');
    });
  });
});
