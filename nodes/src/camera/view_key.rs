//! Naming a camera of a view set: by its view name (a frame's file stem) or by its index.

use anyhow::{Result, bail};

use crate::artifact::View;

/// The index of the view `key` names: a view name first, else an index. The error lists a
/// few names and the index range.
pub fn view_index(views: &[View], key: &str) -> Result<usize> {
    if let Some(i) = views.iter().position(|v| v.name == key) {
        return Ok(i);
    }
    if let Ok(i) = key.trim().parse::<usize>()
        && i < views.len()
    {
        return Ok(i);
    }
    let few: Vec<&str> = views.iter().take(5).map(|v| v.name.as_str()).collect();
    bail!(
        "view '{key}' names no camera: the cameras are named {}{} (or give an index 0..{})",
        few.join(", "),
        if views.len() > 5 { ", ..." } else { "" },
        views.len()
    )
}

/// The view `key` names (see [`view_index`]).
pub fn find_view<'a>(views: &'a [View], key: &str) -> Result<&'a View> {
    Ok(&views[view_index(views, key)?])
}
