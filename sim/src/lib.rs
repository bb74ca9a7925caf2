//! WayFASTER simulator: worlds, true robot dynamics, sensors and RGB-D rendering.
