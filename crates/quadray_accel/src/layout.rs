//! Node orders: the builder's depth-first order, or treelets of child pairs.

use crate::KdNode;

/// `nodes` (root at 0, a padding node at 1, child pairs from 2, each pair's children named
/// by its first index) reordered into treelets: each block of `pairs_per_block` pairs holds
/// a pair and the pairs below it breadth first, so that a walk down the tree crosses
/// several levels per block; the pairs left over start blocks of their own, depth first.
/// The tree is the same, node for node; only indices change.
pub(crate) fn treelets(nodes: &[KdNode], pairs_per_block: usize) -> Vec<KdNode> {
    let pairs_per_block = pairs_per_block.max(1);
    if nodes.len() < 2 || nodes[0].is_leaf() {
        return nodes.to_vec();
    }
    // `moved_to[p / 2]`: the new first index of the pair at old index `p`.
    let mut moved_to = vec![u32::MAX; nodes.len().div_ceil(2)];
    let mut order: Vec<usize> = Vec::with_capacity(nodes.len() / 2);
    let mut roots = vec![nodes[0].first_child()];
    let mut block = std::collections::VecDeque::new();
    while let Some(p) = roots.pop() {
        block.clear();
        block.push_back(p);
        let mut placed = 0;
        while placed < pairs_per_block {
            let Some(q) = block.pop_front() else { break };
            moved_to[q / 2] = (2 + 2 * order.len()) as u32;
            order.push(q);
            placed += 1;
            for c in [&nodes[q], &nodes[q + 1]] {
                if !c.is_leaf() {
                    block.push_back(c.first_child());
                }
            }
        }
        // Reversed, so that the first left over is taken next.
        roots.extend(block.drain(..).rev());
    }
    let child = |n: &KdNode| {
        if n.is_leaf() {
            *n
        } else {
            KdNode::inner(n.axis(), n.split(), moved_to[n.first_child() / 2])
        }
    };
    let mut out = Vec::with_capacity(nodes.len());
    out.push(child(&nodes[0]));
    out.push(nodes[1]);
    for &q in &order {
        out.push(child(&nodes[q]));
        out.push(child(&nodes[q + 1]));
    }
    out
}
