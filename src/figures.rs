//! Figures (paper Figs 2, 9 and 10) drawn with plotters as SVG and PNG.
