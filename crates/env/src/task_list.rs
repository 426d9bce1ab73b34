//! Task lists: navigation tasks given as (scene, start image, goal image) by the source
//! images' names, the form of the paper's evaluation lists.
//!
//! Two encodings are read. The paper's own files (`testdata/Onediff` … `Fivediff` in its
//! code repository) are Python pickles of `[[world, start, goal], …]` with image names
//! without `.jpg`; they start with the pickle protocol byte 0x80 and are read as they are.
//! Anything else is text: one task per line, three fields separated by spaces, tabs or
//! commas, `#` starting a comment.

use std::path::Path;

use crate::error::{EnvError, Result};

/// The first byte of a pickle of protocol 2 or later.
const PICKLE_PROTOCOL_BYTE: u8 = 0x80;

/// One listed task.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ListedTask {
    pub scene: String,
    pub start_image: String,
    pub goal_image: String,
}

/// An image name without AVD's `.jpg`, the form in which lists and scenes are matched.
pub fn image_stem(name: &str) -> &str {
    name.strip_suffix(".jpg").unwrap_or(name)
}

fn listed(path: &Path, entry: usize, fields: &[String]) -> Result<ListedTask> {
    match fields {
        [scene, start, goal] => Ok(ListedTask {
            scene: scene.clone(),
            start_image: image_stem(start).to_string(),
            goal_image: image_stem(goal).to_string(),
        }),
        _ => Err(EnvError::invalid(
            path,
            format!("task {entry}"),
            format!(
                "has {} fields, expected 3 (scene, start image, goal image)",
                fields.len()
            ),
        )),
    }
}

/// Reads a task list, pickle or text, in its order.
pub fn read_task_list(path: &Path) -> Result<Vec<ListedTask>> {
    let bytes = std::fs::read(path).map_err(|e| EnvError::io(path, e))?;
    let rows: Vec<Vec<String>> = if bytes.first() == Some(&PICKLE_PROTOCOL_BYTE) {
        serde_pickle::from_slice(&bytes, serde_pickle::DeOptions::new()).map_err(|e| {
            EnvError::invalid(
                path,
                "*",
                format!("not a pickled list of [scene, start, goal] lists of text: {e}"),
            )
        })?
    } else {
        let text = std::str::from_utf8(&bytes)
            .map_err(|_| EnvError::invalid(path, "*", "is neither a pickle nor UTF-8 text"))?;
        text.lines()
            .map(|line| line.split('#').next().unwrap_or("").trim())
            .filter(|line| !line.is_empty())
            .map(|line| {
                line.split(|c: char| c == ',' || c.is_whitespace())
                    .filter(|f| !f.is_empty())
                    .map(str::to_string)
                    .collect()
            })
            .collect()
    };
    let tasks = rows
        .iter()
        .enumerate()
        .map(|(i, row)| listed(path, i, row))
        .collect::<Result<Vec<_>>>()?;
    if tasks.is_empty() {
        return Err(EnvError::invalid(path, "*", "lists no tasks"));
    }
    Ok(tasks)
}
