//! Redundancy resolution over the elbow angle: safe arcs, arc choice, selection, paths.
