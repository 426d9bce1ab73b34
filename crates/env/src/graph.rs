//! Graph algorithms over the view graph: strongly connected components and
//! breadth-first distances. They only follow stored transitions, so they work on irregular
//! AVD graphs as on procedural ones.

use crate::action::NUM_MOVES;

/// Successor lists: `succ[v]` are the views reached by v's unblocked moves.
pub fn successors(transitions: &[[Option<u32>; NUM_MOVES]]) -> Vec<Vec<u32>> {
    transitions
        .iter()
        .map(|t| t.iter().flatten().copied().collect())
        .collect()
}

/// Predecessor lists: `pred[v]` are the views with a move into v.
pub fn predecessors(transitions: &[[Option<u32>; NUM_MOVES]]) -> Vec<Vec<u32>> {
    let mut pred = vec![Vec::new(); transitions.len()];
    for (v, t) in transitions.iter().enumerate() {
        for &w in t.iter().flatten() {
            pred[w as usize].push(v as u32);
        }
    }
    pred
}

/// Strongly connected components (iterative Tarjan). Returns the component id of every
/// node; ids are dense from 0.
pub fn strongly_connected_components(succ: &[Vec<u32>]) -> Vec<u32> {
    let n = succ.len();
    const UNSEEN: u32 = u32::MAX;
    let mut index = vec![UNSEEN; n];
    let mut low = vec![0u32; n];
    let mut on_stack = vec![false; n];
    let mut stack: Vec<u32> = Vec::new();
    let mut comp = vec![UNSEEN; n];
    let mut next_index = 0u32;
    let mut next_comp = 0u32;
    // Explicit call stack: (node, position in its successor list).
    let mut calls: Vec<(u32, usize)> = Vec::new();
    for root in 0..n as u32 {
        if index[root as usize] != UNSEEN {
            continue;
        }
        calls.push((root, 0));
        index[root as usize] = next_index;
        low[root as usize] = next_index;
        next_index += 1;
        stack.push(root);
        on_stack[root as usize] = true;
        while let Some(&mut (v, ref mut pos)) = calls.last_mut() {
            let vi = v as usize;
            if *pos < succ[vi].len() {
                let w = succ[vi][*pos];
                *pos += 1;
                let wi = w as usize;
                if index[wi] == UNSEEN {
                    index[wi] = next_index;
                    low[wi] = next_index;
                    next_index += 1;
                    stack.push(w);
                    on_stack[wi] = true;
                    calls.push((w, 0));
                } else if on_stack[wi] {
                    low[vi] = low[vi].min(index[wi]);
                }
            } else {
                calls.pop();
                if let Some(&(parent, _)) = calls.last() {
                    let pi = parent as usize;
                    low[pi] = low[pi].min(low[vi]);
                }
                if low[vi] == index[vi] {
                    while let Some(w) = stack.pop() {
                        on_stack[w as usize] = false;
                        comp[w as usize] = next_comp;
                        if w == v {
                            break;
                        }
                    }
                    next_comp += 1;
                }
            }
        }
    }
    comp
}

/// Ids of the nodes in the largest strongly connected component, ascending.
pub fn largest_scc(succ: &[Vec<u32>]) -> Vec<u32> {
    let comp = strongly_connected_components(succ);
    let count = comp.iter().copied().max().map_or(0, |m| m as usize + 1);
    let mut sizes = vec![0usize; count];
    for &c in &comp {
        sizes[c as usize] += 1;
    }
    let Some(best) = (0..count).max_by_key(|&c| (sizes[c], std::cmp::Reverse(c))) else {
        return Vec::new();
    };
    (0..succ.len() as u32)
        .filter(|&v| comp[v as usize] == best as u32)
        .collect()
}

/// Unreachable marker in distance tables.
pub const UNREACHABLE: u16 = u16::MAX;

/// Multi-source BFS over `next` lists (pass predecessor lists to get distances *to* the
/// sources along forward moves).
pub fn bfs_distances(next: &[Vec<u32>], sources: &[u32]) -> Vec<u16> {
    let mut dist = vec![UNREACHABLE; next.len()];
    let mut queue = std::collections::VecDeque::with_capacity(next.len());
    for &s in sources {
        if dist[s as usize] != 0 {
            dist[s as usize] = 0;
            queue.push_back(s);
        }
    }
    while let Some(v) = queue.pop_front() {
        let d = dist[v as usize];
        for &w in &next[v as usize] {
            if dist[w as usize] == UNREACHABLE {
                dist[w as usize] = d.saturating_add(1).min(UNREACHABLE - 1);
                queue.push_back(w);
            }
        }
    }
    dist
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scc_of_a_hand_made_graph() {
        // 0 <-> 1 -> 2 <-> 3, 4 alone; 2,3 cannot return to 0,1.
        let succ = vec![vec![1], vec![0, 2], vec![3], vec![2], vec![]];
        let comp = strongly_connected_components(&succ);
        assert_eq!(comp[0], comp[1]);
        assert_eq!(comp[2], comp[3]);
        assert_ne!(comp[0], comp[2]);
        assert_ne!(comp[4], comp[0]);
        assert_ne!(comp[4], comp[2]);
        let big = largest_scc(&succ);
        assert_eq!(big.len(), 2);
    }

    #[test]
    fn bfs_on_a_chain() {
        let next = vec![vec![1], vec![2], vec![], vec![]];
        let d = bfs_distances(&next, &[0]);
        assert_eq!(d, vec![0, 1, 2, UNREACHABLE]);
    }
}
