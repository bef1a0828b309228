//! Graph-based depth correction (GDC).
