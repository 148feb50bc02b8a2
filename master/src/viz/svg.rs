//! A genome's body tree as an SVG diagram, drawn without simulation: one box per module (its DFS
//! index and hinge angle), edges labelled with the parent's slot, the root emphasised, and the
//! modules that pruning removes from the expressed body drawn dashed and grey.

use modbots_common::body::{Body, SLOTS};
use std::fmt::Write as _;

const SLOT_NAMES: [&str; SLOTS] = ["top", "+x", "−x"];
const W: f64 = 64.0; // module box width
const H: f64 = 34.0; // module box height
const DX: f64 = 84.0; // horizontal pitch
const DY: f64 = 86.0; // vertical pitch
const MARGIN: f64 = 24.0;

/// Positions modules in a tidy tree: leaves left to right in DFS order, parents centred over
/// their children, depth downward. Returns (x, y) centres, by DFS index.
fn positions<L>(body: &Body<L>) -> Vec<(f64, f64)> {
    fn place<L>(
        body: &Body<L>,
        m: usize,
        depth: usize,
        next_leaf: &mut f64,
        out: &mut [(f64, f64)],
    ) -> f64 {
        let children: Vec<usize> = body.modules()[m]
            .children
            .iter()
            .flatten()
            .copied()
            .collect();
        let x = if children.is_empty() {
            let x = *next_leaf;
            *next_leaf += 1.0;
            x
        } else {
            let xs: Vec<f64> = children
                .iter()
                .map(|&c| place(body, c, depth + 1, next_leaf, out))
                .collect();
            (xs[0] + xs[xs.len() - 1]) / 2.0
        };
        out[m] = (x, depth as f64);
        x
    }
    let mut out = vec![(0.0, 0.0); body.len()];
    if !body.is_empty() {
        place(body, 0, 0, &mut 0.0, &mut out);
    }
    out.into_iter()
        .map(|(x, d)| (MARGIN + W / 2.0 + x * DX, MARGIN + 18.0 + H / 2.0 + d * DY))
        .collect()
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// The diagram of `body`; `expressed[m]` says whether module `m` survives pruning. `title` is
/// printed above it.
pub fn body_diagram<L>(body: &Body<L>, expressed: &[bool], title: &str) -> String {
    let at = positions(body);
    let width = at.iter().map(|p| p.0).fold(0.0, f64::max) + W / 2.0 + MARGIN;
    let height = at.iter().map(|p| p.1).fold(0.0, f64::max) + H / 2.0 + MARGIN + 20.0;
    let mut svg = String::new();
    let _ = writeln!(
        svg,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w:.0}" height="{h:.0}" viewBox="0 0 {w:.0} {h:.0}" font-family="sans-serif" font-size="11">"#,
        // Wide enough for the title too (about 6.5 px per character at 12 px).
        w = width.max(2.0 * MARGIN + 6.5 * title.chars().count() as f64),
        h = height
    );
    let _ = writeln!(
        svg,
        r##"<rect width="100%" height="100%" fill="#ffffff"/>"##
    );
    let _ = writeln!(
        svg,
        r##"<text x="{MARGIN}" y="16" font-size="12" fill="#222">{}</text>"##,
        escape(title)
    );
    // Edges first, under the boxes.
    for (p, module) in body.modules().iter().enumerate() {
        for (slot, child) in module.children.iter().enumerate() {
            let Some(c) = *child else { continue };
            let ((x1, y1), (x2, y2)) = (at[p], at[c]);
            let dash = if expressed[c] {
                ""
            } else {
                r#" stroke-dasharray="4 3""#
            };
            let _ = writeln!(
                svg,
                r##"<line x1="{x1:.1}" y1="{:.1}" x2="{x2:.1}" y2="{:.1}" stroke="#777"{dash}/>"##,
                y1 + H / 2.0,
                y2 - H / 2.0
            );
            let _ = writeln!(
                svg,
                r##"<text x="{:.1}" y="{:.1}" text-anchor="middle" fill="#555" font-size="10">{}</text>"##,
                (x1 + x2) / 2.0 + 8.0,
                (y1 + y2) / 2.0,
                SLOT_NAMES[slot]
            );
        }
    }
    for (m, module) in body.modules().iter().enumerate() {
        let (x, y) = at[m];
        let (fill, stroke, dash, text) = match (m, expressed[m]) {
            (0, _) => ("#f3a43b", "#8a4b00", "", "#000"),
            (_, true) => ("#fbd9a6", "#8a4b00", "", "#000"),
            (_, false) => ("#eeeeee", "#999999", r#" stroke-dasharray="4 3""#, "#888"),
        };
        let _ = writeln!(
            svg,
            r#"<rect x="{:.1}" y="{:.1}" width="{W}" height="{H}" rx="5" fill="{fill}" stroke="{stroke}"{dash}/>"#,
            x - W / 2.0,
            y - H / 2.0
        );
        let label = if expressed[m] {
            format!("{m}")
        } else {
            format!("{m} (pruned)")
        };
        let _ = writeln!(
            svg,
            r#"<text x="{x:.1}" y="{:.1}" text-anchor="middle" fill="{text}">{label}</text>"#,
            y - 2.0
        );
        let _ = writeln!(
            svg,
            r#"<text x="{x:.1}" y="{:.1}" text-anchor="middle" fill="{text}" font-size="10">{}°</text>"#,
            y + 11.0,
            module.angle.degrees()
        );
    }
    svg.push_str("</svg>\n");
    svg
}

#[cfg(test)]
mod tests {
    use super::*;
    use modbots_common::body::{Angle, TreeNode};

    #[test]
    fn every_module_and_edge_is_drawn_and_pruned_ones_are_marked() {
        let mut root = TreeNode::leaf(Angle::D0, ());
        let mut side = TreeNode::leaf(Angle::D90, ());
        side.children[0] = Some(Box::new(TreeNode::leaf(Angle::D180, ())));
        root.children[1] = Some(Box::new(side));
        root.children[0] = Some(Box::new(TreeNode::leaf(Angle::D270, ())));
        let body = Body::from_tree(root);
        let expressed = [true, true, true, false];
        let svg = body_diagram(&body, &expressed, "a <test> body");
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert_eq!(svg.matches("<rect x=").count(), 4);
        assert_eq!(svg.matches("<line ").count(), 3);
        assert_eq!(svg.matches("(pruned)").count(), 1);
        assert!(svg.contains("a &lt;test&gt; body"));
        for label in ["top", "+x", "0°", "90°", "180°", "270°"] {
            assert!(svg.contains(label), "{label} missing");
        }
    }
}
