//! Planning and running a [`crate::graph::model::FlatGraph`] against the cache.
