//! The only file that imports clarabel: the elbow-angle QPs.
