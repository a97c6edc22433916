//! The bouncing map as SVG (and PNG through resvg, PDF through svg2pdf): one renderer
//! for the page, the downloads and `bouncemap plot`. By default laid out as in Seizinger
//! & Kley 2013 (Figs. 5–8): the collision velocity v along x on a log axis, the filling
//! factor φ up y, a cell's fill its growth factor γ (the largest fragment over the total
//! mass) from green (sticking, γ = 1) through yellow (γ ≈ 0.5, the bouncing of equals)
//! to red (fragmentation, γ → 0). `Style` chooses the transpose, viridis or one colour
//! per outcome, the heading and cm/s. Bouncing (γ₂ large, γ + γ₂ ≈ 1, docs/physics.md
//! §10) is told apart from a γ ≈ 0.5 fragmentation by hatching; cells not finished
//! show their state. A sweep over orientations or sizes is a grid of panels with
//! shared axes.

use crate::figure::{esc, Axis, Panel, Scale, Svg, Ticks};
use std::fmt::Write;
use wire::map::Map;
use wire::{JobState, Majority, MapColour, MapLayout, MapRule, MapTitle, Units};

const PANEL_W: f64 = 300.0;
const PANEL_H: f64 = 300.0;
const MARGIN_L: f64 = 62.0;
const MARGIN_B: f64 = 48.0;
const LEGEND_W: f64 = 240.0;
/// Cells with no decided orientation: light grey with dots (undecided), dark grey
/// with a white cross-hatch (inaccurate); apart from the γ ramp in colour and in grey.
const UNDECIDED_FILL: &str = "#d4d4d4";
const INACCURATE_FILL: &str = "#6b6b6b";

/// Linear between colour stops (γ, rgb) over [0, 1]; NaN is 0.
fn ramp(stops: &[(f64, [f64; 3])], g: f64) -> String {
    let g = if g.is_nan() { 0.0 } else { g.clamp(0.0, 1.0) };
    let k = stops.iter().rposition(|(at, _)| *at <= g).unwrap_or(0).min(stops.len() - 2);
    let ((a, ca), (b, cb)) = (stops[k], stops[k + 1]);
    let t = (g - a) / (b - a);
    let mix = |i: usize| (ca[i] + (cb[i] - ca[i]) * t).round() as u8;
    format!("#{:02x}{:02x}{:02x}", mix(0), mix(1), mix(2))
}

/// γ → colour as the paper reads its maps (issue 43; Seizinger & Kley 2013, Fig. 5: "the
/// green areas indicate sticking, the upper left yellow areas bouncing, and the color
/// gradient from green to yellow to red on the right marks the transition from sticking
/// to fragmentation"): green at γ = 1, yellow at 0.5 (two equal bodies that bounce keep
/// half the mass each), red at 0. ColorBrewer's RdYlGn stops. Not monotonic in
/// lightness (yellow is lightest): bouncing keeps its hatching, and `viridis` or
/// `outcome` is the choice for a greyscale print.
pub fn gamma_colour(g: f64) -> String {
    const STOPS: [(f64, [f64; 3]); 5] = [
        (0.0, [165.0, 0.0, 38.0]),
        (0.25, [244.0, 109.0, 67.0]),
        (0.5, [254.0, 224.0, 139.0]),
        (0.75, [166.0, 217.0, 106.0]),
        (1.0, [26.0, 152.0, 80.0]),
    ];
    ramp(&STOPS, g)
}

/// γ → colour on viridis (issue 31): dark purple (fragmentation, γ → 0) through teal
/// (γ ≈ 0.5) to yellow (sticking, γ = 1): distinguishable with the common colour-vision
/// deficiencies and monotonic in lightness, so it reads in greyscale too. Linear between
/// viridis at 0, ¼, ½, ¾ and 1.
pub fn viridis(g: f64) -> String {
    const STOPS: [(f64, [f64; 3]); 5] = [
        (0.0, [68.0, 1.0, 84.0]),
        (0.25, [59.0, 82.0, 139.0]),
        (0.5, [33.0, 145.0, 140.0]),
        (0.75, [94.0, 201.0, 98.0]),
        (1.0, [253.0, 231.0, 37.0]),
    ];
    ramp(&STOPS, g)
}

/// A cell's fill for γ under a colour mode that colours by γ.
fn cell_colour(mode: MapColour, g: f64) -> String {
    match mode {
        MapColour::Viridis => viridis(g),
        MapColour::Paper | MapColour::Outcome => gamma_colour(g),
    }
}

/// One colour per outcome (`colour=outcome`, issue 43): Okabe & Ito's bluish green,
/// yellow and orange with Tol's wine, so that they differ in lightness (a greyscale
/// print keeps them apart) and under deuteranopia and protanopia (tested). Undecided and
/// inaccurate cells keep their own fills and patterns.
pub fn outcome_colour(m: Majority) -> &'static str {
    match m {
        Majority::Sticking => "#009e73",
        Majority::Bouncing => "#f0e442",
        Majority::Fragmentation => "#882255",
        Majority::Mixed => "#e69f00",
        Majority::Undecided => UNDECIDED_FILL,
        Majority::Inaccurate => INACCURATE_FILL,
    }
}

/// Relative luminance (sRGB weights) of a `#rrggbb` colour, 0–255: what a greyscale
/// print keeps.
#[cfg(test)]
fn grey(hex: &str) -> f64 {
    let c = |i: usize| u8::from_str_radix(&hex[1 + 2 * i..3 + 2 * i], 16).unwrap() as f64;
    0.2126 * c(0) + 0.7152 * c(1) + 0.0722 * c(2)
}

/// What a character of the title takes at 15 px bold, generously (DejaVu Sans Bold's
/// widest common letters are ~0.6 em).
const TITLE_CHAR_PX: f64 = 9.2;

/// The width (px) the figure's title takes (the tests check the wrapped lines with it).
#[cfg(test)]
fn title_width(title: &str) -> f64 {
    title.chars().count() as f64 * TITLE_CHAR_PX
}

/// What a panel shows of a cell (a collision, or the average of its orientations).
struct Shown {
    phi_index: usize,
    v_index: usize,
    /// Cells of the axes it covers per direction (an adaptive sweep's coarser cells);
    /// drawn in order of `level`, finer on top.
    span: usize,
    level: u32,
    /// Where the cell is sampled (its own φ and v).
    at: (Option<f64>, Option<f64>),
    job_id: Option<i64>,
    state: JobState,
    gamma: Option<f64>,
    gamma2: Option<f64>,
    outcome: Option<Majority>,
    /// Average cells: how many orientations gave each outcome ("2 sticking, 1 bouncing").
    counts: Option<String>,
    /// Average cells whose orientations gave more than one outcome.
    disagree: bool,
    /// Average cells: mean ± standard deviation of γ, γ₂ and the restitution.
    moments: Option<String>,
    /// Finished collisions of the cell that are undecided and inaccurate (for an
    /// orientation's cell, 1 or 0), the largest energy error and the time steps.
    undecided: usize,
    inaccurate: usize,
    max_error: Option<f64>,
    dt_s: Option<[f64; 2]>,
    /// Each body's fate (`wire::fate`): the orientation's, or the average's leading one
    /// (none on a tie), and for an average the fates' shares and the moments of the
    /// accretion efficiency and the compaction.
    fate: Option<wire::Fate>,
    fates: Option<String>,
    /// Average cells: the stability probes among its collisions, and whether one decided
    /// otherwise than its original (`wire::probe`; the cell is then marginal).
    probes: usize,
    marginal: bool,
}

/// "energy error ≤ 3.1e-3, dt 3e-10 s" (or "dt 3e-11–3e-10 s") for a cell's tooltip.
fn trust_note(max_error: Option<f64>, dt_s: Option<[f64; 2]>) -> String {
    let mut parts = Vec::new();
    if let Some(e) = max_error {
        parts.push(format!("energy error {}{e:.2e}", if e.is_nan() { "" } else { "≤ " }));
    }
    if let Some([a, b]) = dt_s {
        parts.push(if a == b { format!("dt {a:.2e} s") } else { format!("dt {a:.2e}–{b:.2e} s") });
    }
    parts.join(", ")
}

/// Cell boundaries around sorted centres: midpoints, the ends mirrored.
fn edges(c: &[f64]) -> Vec<f64> {
    match c.len() {
        0 => vec![],
        1 => vec![c[0] - 0.5, c[0] + 0.5],
        n => {
            let mut e = vec![c[0] - (c[1] - c[0]) / 2.0];
            e.extend(c.windows(2).map(|w| (w[0] + w[1]) / 2.0));
            e.push(c[n - 1] + (c[n - 1] - c[n - 2]) / 2.0);
            e
        }
    }
}

fn fmt_v(v: f64) -> String {
    if v >= 1.0 {
        format!("{}", (v * 100.0).round() / 100.0)
    } else {
        let s = format!("{:.3}", v);
        s.trim_end_matches('0').to_string()
    }
}

/// The most orientation panels a map draws beside its average.
pub const MAX_ORIENTATION_PANELS: usize = 15;

/// One size pair of a map for a figure (a sweep over sizes draws one per figure), and
/// what the title adds ("— 6 µm on 8 µm (size pair 0 of 0–2)"; nothing for equal bodies of
/// one size). `size` is an index `Sizes::parse` took (it names the range of a bad one);
/// a map without size pairs is drawn whole.
pub fn of_size(map: &Map, size: usize) -> (Map, String) {
    let pairs = map.size_pairs.len();
    let Some([dp, dt]) = map.size_pairs.get(size).copied() else { return (map.clone(), String::new()) };
    let mut words = String::new();
    if pairs > 1 || dp != dt {
        words = format!(" — {dp} µm on {dt} µm");
        if pairs > 1 {
            // Numbered from 0, as `plot --size`, `status` and the page number them.
            words.push_str(&format!(" (size pair {size} of 0–{})", pairs - 1));
        }
    }
    (map.of_size(size), words)
}

/// How a map figure is drawn (issue 43): what colours the cells (`rule`, and under the γ
/// rule `colour`), where the axes go, the heading, and the velocity unit. The default is
/// the paper's figure: v along x on a log axis, φ up y, γ green → yellow → red, m/s.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Style {
    pub rule: MapRule,
    pub layout: MapLayout,
    pub colour: MapColour,
    pub title: MapTitle,
    /// `si`: m/s; `cgs`: cm/s (as DustPy's and the paper's velocities).
    pub units: Units,
}

impl Style {
    /// What a velocity in m/s is multiplied by on the axes and in the tooltips.
    fn v_factor(&self) -> f64 {
        match self.units {
            Units::Si => 1.0,
            Units::Cgs => 100.0,
        }
    }
    fn v_unit(&self) -> &'static str {
        match self.units {
            Units::Si => "m/s",
            Units::Cgs => "cm/s",
        }
    }
}

/// The map (the JSON of `/api/v1/sweeps/{id}/map`) as SVG in the paper's style.
/// `interactive` adds what the page uses: `data-*` attributes, focusable cells and a
/// `<title>` each.
pub fn map_svg(map: &Map, title: &str, interactive: bool) -> String {
    map_svg_styled(map, title, interactive, &Style::default())
}

/// One panel of a figure: its title, the map it draws and which orientation (none: the
/// average over them).
struct PanelOf<'a> {
    label: String,
    map: &'a Map,
    orient: Option<usize>,
}

/// The map as SVG, drawn in `style`: the average over orientations, then (a sweep over
/// orientations) each orientation, as a grid of panels with shared axes.
pub fn map_svg_styled(map: &Map, title: &str, interactive: bool, style: &Style) -> String {
    let n_orient = map.orientations as usize;
    // Panels: the average first, then each orientation (only the average for one).
    let mut panels = vec![PanelOf { label: "average over orientations".into(), map, orient: None }];
    if n_orient > 1 {
        // At most `MAX_ORIENTATION_PANELS` of them (64 orientations × 16 pairs made 1025
        // panels: a 40-billion-byte PNG); the average is over all.
        let shown = n_orient.min(MAX_ORIENTATION_PANELS);
        panels.extend((0..shown).map(|o| PanelOf { label: format!("orientation {}", o + 1), map, orient: Some(o) }));
        if shown < n_orient {
            panels[0].label = format!("average over all {n_orient} orientations ({shown} drawn)");
        }
    } else {
        panels[0].label = "head-on".into();
    }
    draw_figure(map, &panels, title, interactive, style)
}

/// A sweep over sizes as one figure (issue 43): a panel per size pair (its average over
/// orientations), numbered as `size` numbers them, on shared axes, as a paper's
/// multi-panel figure.
pub fn sizes_svg(map: &Map, title: &str, interactive: bool, style: &Style) -> String {
    let maps: Vec<Map> = (0..map.size_pairs.len().max(1)).map(|k| map.of_size(k)).collect();
    let panels: Vec<PanelOf> = maps
        .iter()
        .enumerate()
        .map(|(k, m)| PanelOf {
            label: match map.size_pairs.get(k) {
                Some([p, t]) => format!("{k}: {p} µm on {t} µm"),
                None => "head-on".into(),
            },
            map: m,
            orient: None,
        })
        .collect();
    draw_figure(map, &panels, title, interactive, style)
}

/// " — cancelled: 7 of 12 collisions finished" for a map with cancelled collisions (a
/// cancelled sweep's figure says so in its title, issue 43); nothing otherwise.
fn cancelled_words(map: &Map) -> String {
    let first_runs: Vec<_> = map.cells.iter().filter(|c| c.probe_of.is_none()).collect();
    let cancelled = first_runs.iter().filter(|c| c.state == JobState::Cancelled).count();
    if cancelled == 0 {
        return String::new();
    }
    let done = first_runs.iter().filter(|c| c.state == JobState::Succeeded).count();
    format!(" — cancelled: {done} of {} collisions finished", first_runs.len())
}

/// `text` broken at spaces into lines of at most `chars` characters (a word longer than
/// that is a line of its own).
fn wrap(text: &str, chars: usize) -> Vec<String> {
    let mut lines: Vec<String> = Vec::new();
    for word in text.split(' ') {
        match lines.last_mut() {
            Some(l) if l.chars().count() + 1 + word.chars().count() <= chars => {
                l.push(' ');
                l.push_str(word);
            }
            _ => lines.push(word.to_string()),
        }
    }
    lines
}

/// Between panels of a grid with shared axes: room for the panel's title above it, and
/// (only on the left and the bottom) for tick and axis labels.
const SHARED_GAP_X: f64 = 18.0;
const SHARED_GAP_Y: f64 = 30.0;
/// Between the panels and the legend.
const LEGEND_GAP: f64 = 24.0;

fn draw_figure(map: &Map, panels: &[PanelOf], title: &str, interactive: bool, style: &Style) -> String {
    let (phis, vels) = (&map.filling_factors, &map.velocities_m_s);
    let per_row = panels.len().clamp(1, 4);
    let rows = panels.len().div_ceil(per_row);
    let panels_w = per_row as f64 * PANEL_W + (per_row - 1) as f64 * SHARED_GAP_X;
    let w = MARGIN_L + panels_w + LEGEND_GAP + LEGEND_W;
    // The heading wrapped to the figure's width (a long name no longer widens the canvas
    // and leaves it empty, issue 43): 15 px bold is at most ~9.2 px a character.
    let title = format!("{title}{}", cancelled_words(map));
    let chars = ((w - MARGIN_L - 10.0) / TITLE_CHAR_PX).floor().max(10.0) as usize;
    let mut heading = wrap(&title, chars);
    match style.title {
        MapTitle::Full => {}
        MapTitle::Short => {
            if heading.len() > 1 {
                heading.truncate(1);
                heading[0].push('…');
            }
        }
        MapTitle::None => heading.clear(),
    }
    let summary_line = style.title == MapTitle::Full;
    let mut top = 10.0 + 20.0 * heading.len() as f64 + if summary_line { 20.0 } else { 0.0 };
    // Room for the first row's panel titles.
    top += 24.0;
    // The legend (its own height), then the height: whichever of the panels and the
    // legend reaches lower.
    let u = map.undecided();
    let lx = MARGIN_L + panels_w + LEGEND_GAP;
    let (legend_svg, legend_bottom) = legend(map, &u, lx, top, style);
    let panels_bottom = top + rows as f64 * PANEL_H + (rows - 1) as f64 * SHARED_GAP_Y + MARGIN_B;
    let h = (panels_bottom.max(legend_bottom) + 10.0).ceil();
    let mut svg = Svg::new(w, h, &title, 12.0, None);
    for (k, line) in heading.iter().enumerate() {
        svg.raw(&format!(
            "<text class=\"heading\" x=\"{MARGIN_L}\" y=\"{}\" font-size=\"15\" font-weight=\"bold\">{}</text>\n",
            26.0 + 20.0 * k as f64,
            esc(line)
        ));
    }
    svg.raw(
        r##"<defs><pattern id="hatch" width="6" height="6" patternUnits="userSpaceOnUse" patternTransform="rotate(45)"><line x1="0" y1="0" x2="0" y2="6" stroke="#333" stroke-width="1.4" stroke-opacity="0.55"/></pattern><pattern id="undecided" width="7" height="7" patternUnits="userSpaceOnUse"><circle cx="3.5" cy="3.5" r="1.3" fill="#1a202c"/></pattern><pattern id="inaccurate" width="7" height="7" patternUnits="userSpaceOnUse"><path d="M0,0L7,7M7,0L0,7" stroke="#ffffff" stroke-width="1.3"/></pattern></defs>
"##,
    );
    // One line under the title: how much of the map is not decided.
    if summary_line {
        let summary = if u.undecided + u.inaccurate == 0 {
            format!("all {} finished cells decided within the energy tolerance", u.finished_cells)
        } else {
            format!(
                "not decided: {} of {} cells, {} more in part ({} undecided, {} inaccurate collisions)",
                u.cells_without_outcome, u.finished_cells, u.cells_with_some, u.undecided, u.inaccurate
            )
        };
        svg.raw(&format!(
            r##"<text class="undecided-summary" x="{MARGIN_L}" y="{}" font-size="11" fill="#4a5568">{}</text>
"##,
            26.0 + 20.0 * heading.len() as f64 - 2.0,
            esc(&summary)
        ));
    }
    if phis.is_empty() || vels.is_empty() {
        svg.raw(&legend_svg);
        return svg.finish();
    }
    let mut s = String::new();
    // φ linear; log10 v (m/s inside; the axis' labels in the style's unit).
    let pe = edges(phis);
    let lv: Vec<f64> = vels.iter().map(|v| v.log10()).collect();
    let ve = edges(&lv);
    let (p0, p1) = (pe[0], *pe.last().unwrap());
    let (v0, v1) = (ve[0], *ve.last().unwrap());
    let shift = style.v_factor().log10();
    let phi_axis = |show: bool| Axis {
        lo: p0,
        hi: p1,
        scale: Scale::Linear,
        ticks: if show {
            crate::figure::linear_ticks(p0, p1, 8)
        } else {
            unlabelled(crate::figure::linear_ticks(p0, p1, 8))
        },
        label: if show { format!("filling factor φ ({})", map.filling_factor_definition) } else { String::new() },
    };
    let v_axis = |show: bool| {
        let ticks: Vec<(f64, String)> =
            crate::figure::log_ticks(v0 + shift, v1 + shift).into_iter().map(|(at, l)| (at - shift, l)).collect();
        Axis {
            lo: v0,
            hi: v1,
            scale: Scale::Linear,
            ticks: if show { ticks } else { unlabelled(ticks) },
            label: if show { format!("collision velocity v ({}, log)", style.v_unit()) } else { String::new() },
        }
    };
    for (k, p) in panels.iter().enumerate() {
        let (col, row) = (k % per_row, k / per_row);
        let ox = MARGIN_L + col as f64 * (PANEL_W + SHARED_GAP_X);
        let oy = top + row as f64 * (PANEL_H + SHARED_GAP_Y);
        let g = Geometry { phis, vels, pe: &pe, ve: &ve, ox, oy, p: (p0, p1), v: (v0, v1), style };
        let mut cells = panel_cells(p.map, p.orient, style.rule);
        let _ = writeln!(
            s,
            r#"<g class="panel" data-orientation="{}">"#,
            p.orient.map(|o| o.to_string()).unwrap_or("avg".into())
        );
        cells.sort_by_key(|c| c.level);
        for c in &cells {
            draw_cell(&mut s, c, &g, interactive, p.orient);
        }
        s.push_str("</g>\n");
        if p.orient.is_none() {
            draw_boundaries(&mut s, p.map, &g);
        }
        // Shared axes: tick labels and the axis' name on the left column and the lowest
        // panel of each column only; ticks on every panel.
        let (left, lowest) = (col == 0, k + per_row >= panels.len());
        let (x, y) = match style.layout {
            MapLayout::Paper => (v_axis(lowest), phi_axis(left)),
            MapLayout::Transposed => (phi_axis(lowest), v_axis(left)),
        };
        let axes = Panel {
            left: ox,
            top: oy,
            width: PANEL_W,
            height: PANEL_H,
            x,
            y,
            title: p.label.clone(),
            ticks: Ticks::Marks,
        };
        svg.raw(&std::mem::take(&mut s));
        axes.draw_axes(&mut svg);
    }
    svg.raw(&legend_svg);
    svg.finish()
}

/// The same ticks without their labels (an inner panel of shared axes).
fn unlabelled(ticks: Vec<(f64, String)>) -> Vec<(f64, String)> {
    ticks.into_iter().map(|(at, _)| (at, String::new())).collect()
}

/// Where a panel's cells go: the cell edges of its φ and log v axes, the panel's origin
/// and the style's layout.
struct Geometry<'a> {
    phis: &'a [f64],
    vels: &'a [f64],
    /// φ's cell edges and log₁₀ v's (m/s).
    pe: &'a [f64],
    ve: &'a [f64],
    ox: f64,
    oy: f64,
    p: (f64, f64),
    v: (f64, f64),
    style: &'a Style,
}

impl Geometry<'_> {
    /// The pixel of (φ, log₁₀ v).
    fn at(&self, phi: f64, lv: f64) -> (f64, f64) {
        let fp = (phi - self.p.0) / (self.p.1 - self.p.0);
        let fv = (lv - self.v.0) / (self.v.1 - self.v.0);
        match self.style.layout {
            MapLayout::Paper => (self.ox + fv * PANEL_W, self.oy + PANEL_H - fp * PANEL_H),
            MapLayout::Transposed => (self.ox + fp * PANEL_W, self.oy + PANEL_H - fv * PANEL_H),
        }
    }

    /// The pixel rectangle (left, top, right, bottom) of φ edges `i..i1` and v edges
    /// `j..j1`.
    fn rect(&self, (i, i1): (usize, usize), (j, j1): (usize, usize)) -> (f64, f64, f64, f64) {
        let (xa, ya) = self.at(self.pe[i], self.ve[j]);
        let (xb, yb) = self.at(self.pe[i1], self.ve[j1]);
        (xa.min(xb), ya.min(yb), xa.max(xb), ya.max(yb))
    }
}

/// Whether the γ rule hatches a cell of this outcome (bouncing; an average's tie). An
/// exhaustive match: a new outcome class does not compile until it is given its mark
/// (beside its γ colour every class would look alike).
fn hatched_by_gamma(m: Majority, average: bool) -> bool {
    match m {
        Majority::Bouncing => true,
        Majority::Mixed => average,
        Majority::Sticking | Majority::Fragmentation | Majority::Undecided | Majority::Inaccurate => false,
    }
}

/// The colour of a fate (Okabe & Ito's colour-blind safe set; bouncing is also hatched).
pub fn fate_colour(f: wire::Fate) -> &'static str {
    match f {
        wire::Fate::Sticking => "#0072b2",
        wire::Fate::MassTransfer => "#56b4e9",
        wire::Fate::Bouncing => "#e69f00",
        wire::Fate::Erosion => "#d55e00",
        wire::Fate::Fragmentation => "#cc79a7",
    }
}

/// A finished cell without a fate (results of earlier workers, or no decided run), and
/// an average whose orientations' fates tie.
const NO_FATE_FILL: &str = "#e8e8e8";
const TIED_FATE_FILL: &str = "#8c8c8c";

/// An average's leading fate; none on a tie or where none is recorded.
fn lead_fate(c: &wire::map::AverageCell) -> Option<wire::Fate> {
    let best = c.fates.values().map(|s| s.count).max()?;
    let mut lead = c.fates.iter().filter(|(_, s)| s.count == best).map(|(f, _)| *f);
    let first = lead.next();
    if lead.next().is_some() {
        None
    } else {
        first
    }
}

/// "fates: 2 bouncing (p 0.67, 95 % 0.21–0.94), 1 sticking …; ε 0.33 ± 0.58; Δφ 0.002 ± 0.001".
fn fates_note(c: &wire::map::AverageCell) -> Option<String> {
    if c.fates.is_empty() {
        return None;
    }
    let parts: Vec<String> = c
        .fates
        .iter()
        .map(|(f, s)| format!("{} {f} (p {:.2}, 95 % {:.2}–{:.2})", s.count, s.p, s.low, s.high))
        .collect();
    let m = &c.moments;
    let mut out = format!("fates: {}", parts.join(", "));
    for (name, x) in [("ε", m.accretion_efficiency), ("Δφ", m.delta_phi), ("Δφ_g", m.delta_phi_gyration)] {
        if let Some(x) = x {
            out.push_str(&format!("; {name} {:.3} ± {:.3}", x.mean, x.sd));
        }
    }
    Some(out)
}

/// One collision's fate, accretion efficiency and compaction for its tooltip.
fn fate_note_of_one(c: &wire::map::MapCell) -> Option<String> {
    let f = c.fate?;
    let mut out = format!("fate {f}");
    for (name, x) in [("ε", c.accretion_efficiency), ("Δφ", c.delta_phi), ("Δφ_g", c.delta_phi_gyration)] {
        if let Some(x) = x {
            out.push_str(&format!(", {name} {x:.3}"));
        }
    }
    Some(out)
}

/// The cells a panel draws: the averages over orientations (`orient` none) or one
/// orientation's collisions, at impact parameter 0.
fn panel_cells(map: &Map, orient: Option<usize>, rule: MapRule) -> Vec<Shown> {
    match orient {
        None => map
            .average
            .iter()
            .filter(|c| c.b_index == 0)
            .map(|c| Shown {
                phi_index: c.phi_index,
                v_index: c.v_index,
                span: c.span.max(1),
                level: c.level,
                at: (c.filling_factor, c.velocity_m_s),
                job_id: c.job_id,
                state: c.state,
                gamma: c.gamma,
                gamma2: c.gamma2,
                outcome: c.outcome,
                counts: (!c.outcomes.is_empty()).then(|| {
                    let parts: Vec<String> = c
                        .outcomes
                        .iter()
                        .map(|(o, s)| format!("{} {o} (p {:.2}, 95 % {:.2}–{:.2})", s.count, s.p, s.low, s.high))
                        .collect();
                    format!("{} of {}: {}", c.done, c.of, parts.join(", "))
                }),
                disagree: if rule == MapRule::Fate { c.fates.len() > 1 } else { c.disagree },
                undecided: c.undecided,
                inaccurate: c.inaccurate,
                max_error: c.max_energy_error_rel,
                dt_s: c.dt_s,
                fate: lead_fate(c),
                fates: fates_note(c),
                probes: c.probes,
                marginal: c.marginal,
                moments: {
                    let m = &c.moments;
                    let f = |name: &str, x: Option<wire::map::Moments>| {
                        x.map(|x| format!("{name} {:.3} ± {:.3} (n {})", x.mean, x.sd, x.n))
                    };
                    let parts: Vec<String> = [f("γ", m.gamma), f("γ₂", m.gamma2), f("restitution", m.restitution)]
                        .into_iter()
                        .flatten()
                        .collect();
                    (!parts.is_empty()).then(|| parts.join("; "))
                },
            })
            .collect(),
        Some(o) => map
            .cells
            .iter()
            // An orientation's panel shows its collisions as first run; a stability
            // probe counts in the average's shares.
            .filter(|c| c.orientation_index == o && c.b_index == 0 && c.probe_of.is_none())
            .map(|c| Shown {
                phi_index: c.phi_index,
                v_index: c.v_index,
                span: c.span.max(1),
                level: c.level,
                at: (c.filling_factor, c.velocity_m_s),
                job_id: Some(c.job_id),
                state: c.state,
                gamma: c.gamma,
                gamma2: c.gamma2,
                outcome: c.outcome.map(Majority::from),
                counts: None,
                disagree: false,
                moments: None,
                undecided: usize::from(c.outcome == Some(wire::Outcome::Undecided)),
                inaccurate: usize::from(c.outcome == Some(wire::Outcome::Inaccurate)),
                max_error: c.energy_error_rel,
                dt_s: c.dt_s.map(|d| [d, d]),
                fate: c.fate,
                fates: fate_note_of_one(c),
                probes: 0,
                marginal: false,
            })
            .collect(),
    }
}

/// One cell of a panel: its fill by the rule, its marks (hatch, undecided, partial,
/// disagreement, dead), its tooltip and (`interactive`) its data attributes.
fn draw_cell(s: &mut String, c: &Shown, g: &Geometry, interactive: bool, orient: Option<usize>) {
    let rule = g.style.rule;
    let (i, j) = (c.phi_index, c.v_index);
    if i >= g.phis.len() || j >= g.vels.len() {
        return;
    }
    let (i1, j1) = ((i + c.span).min(g.phis.len()), (j + c.span).min(g.vels.len()));
    let (phi, v) = (c.at.0.unwrap_or(g.phis[i]), c.at.1.unwrap_or(g.vels[j]));
    let (cx0, cy0, cx1, cy1) = g.rect((i, i1), (j, j1));
    let (gamma, gamma2) = (c.gamma, c.gamma2);
    // A finished collision's drawn outcome; none for a job not finished.
    let done = if c.state == JobState::Succeeded { c.outcome } else { None };
    let (fill, stroke, dash) = match (c.state, done, gamma) {
        // No decided orientation: drawn apart from every outcome (and from
        // each other) in colour and in grey.
        (JobState::Succeeded, Some(Majority::Undecided), _) => (UNDECIDED_FILL.to_string(), "#ffffff", ""),
        (JobState::Succeeded, Some(Majority::Inaccurate), _) => (INACCURATE_FILL.to_string(), "#ffffff", ""),
        (JobState::Succeeded, ..) if rule == MapRule::Fate => {
            // An average whose fates tie has shares but no lead.
            let none = if c.fates.is_some() { TIED_FATE_FILL } else { NO_FATE_FILL };
            (c.fate.map_or(none, fate_colour).to_string(), "#ffffff", "")
        }
        (JobState::Succeeded, Some(m), _) if g.style.colour == MapColour::Outcome => {
            (outcome_colour(m).to_string(), "#ffffff", "")
        }
        (JobState::Succeeded, _, Some(gm)) => (cell_colour(g.style.colour, gm), "#ffffff", ""),
        (JobState::Succeeded, _, None) => ("#e8e8e8".to_string(), "#ffffff", ""),
        (JobState::Leased, ..) => ("#d9d9d9".to_string(), "#2b6cb0", r#" stroke-dasharray="4 2""#),
        (JobState::Failed, ..) => ("#f2f2f2".to_string(), "#c53030", r#" stroke-dasharray="2 2""#),
        (JobState::Dead, ..) => ("#ffffff".to_string(), "#c53030", ""),
        (JobState::Cancelled, ..) => ("#ffffff".to_string(), "#a0a0a0", ""),
        (JobState::Waiting, ..) => ("#f4f4f4".to_string(), "#ffffff", ""),
        (JobState::Queued, ..) => ("#e8e8e8".to_string(), "#ffffff", ""),
    };
    let outcome = c.outcome.map(|o| o.name()).unwrap_or("");
    let state = c.state.name();
    let (wx, wy) = (cx1 - cx0, cy1 - cy0);
    let provisional = if c.outcome.is_some_and(|o| matches!(o, Majority::Undecided | Majority::Inaccurate)) {
        " (provisional)"
    } else {
        ""
    };
    let missing = match (c.undecided, c.inaccurate) {
        (0, 0) => String::new(),
        (u, 0) => format!("; {u} undecided (time limit)"),
        (0, i) => format!("; {i} inaccurate (energy error over the tolerance)"),
        (u, i) => format!("; {u} undecided, {i} inaccurate"),
    };
    let trust = trust_note(c.max_error, c.dt_s);
    let probed = match (c.probes, c.marginal) {
        (0, _) => String::new(),
        (n, true) => format!("; marginal: a stability probe decided otherwise ({n} probe(s), counted in the shares)"),
        (n, false) => format!("; {n} stability probe(s) agreed"),
    };
    let tip = format!(
        "φ = {:.3}, v = {} {}: {}{}{}{}{missing}{probed}{}",
        phi,
        fmt_v(v * g.style.v_factor()),
        g.style.v_unit(),
        if c.state == JobState::Succeeded { outcome.to_string() } else { state.to_string() },
        match (gamma, gamma2) {
            (Some(g), Some(g2)) => format!(", γ = {g:.3}, γ₂ = {g2:.3}{provisional}"),
            _ => String::new(),
        },
        c.counts.as_ref().map(|k| format!("; {k}")).unwrap_or_default(),
        c.fates.as_ref().map(|k| format!("; {k}")).unwrap_or_default(),
        if trust.is_empty() { String::new() } else { format!("; {trust}") }
    );
    let attrs = if interactive {
        format!(
            r#" class="cell" tabindex="0" role="button" aria-label="{tip}" data-job="{}" data-phi="{}" data-v="{}" data-gamma="{}" data-gamma2="{}" data-outcome="{}" data-state="{}" data-orientation="{}" data-counts="{}" data-moments="{}" data-level="{}" data-span="{}" data-undecided="{}" data-inaccurate="{}" data-max-error="{}" data-dt="{}" data-fate="{}" data-marginal="{}""#,
            c.job_id.map(|x| x.to_string()).unwrap_or_default(),
            phi,
            v,
            gamma.map(|g| g.to_string()).unwrap_or_default(),
            gamma2.map(|g| g.to_string()).unwrap_or_default(),
            esc(outcome),
            state,
            orient.map(|o| o.to_string()).unwrap_or("avg".into()),
            esc(c.counts.as_deref().unwrap_or("")),
            esc(c.moments.as_deref().unwrap_or("")),
            c.level,
            c.span,
            c.undecided,
            c.inaccurate,
            c.max_error.map(|e| e.to_string()).unwrap_or_default(),
            c.dt_s.map(|d| format!("{}/{}", d[0], d[1])).unwrap_or_default(),
            c.fate.map(|f| f.name()).unwrap_or(""),
            c.marginal,
            tip = esc(&tip)
        )
    } else {
        String::new()
    };
    let _ = write!(
        s,
        r#"<rect x="{cx0:.2}" y="{cy0:.2}" width="{wx:.2}" height="{wy:.2}" fill="{fill}" stroke="{stroke}" stroke-width="1"{dash}{attrs}><title>{}</title></rect>"#,
        esc(&tip)
    );
    let hatched = match rule {
        MapRule::Gamma => done.is_some_and(|m| hatched_by_gamma(m, orient.is_none())),
        MapRule::Fate => done.is_some() && c.fate == Some(wire::Fate::Bouncing),
    };
    if hatched {
        let _ = write!(
            s,
            r#"<rect x="{cx0:.2}" y="{cy0:.2}" width="{wx:.2}" height="{wy:.2}" fill="url(#hatch)" pointer-events="none"/>"#
        );
    }
    if let Some(o @ (Majority::Undecided | Majority::Inaccurate)) = done {
        let pattern = o.name();
        let _ = write!(
            s,
            r#"<rect class="{pattern}" x="{cx0:.2}" y="{cy0:.2}" width="{wx:.2}" height="{wy:.2}" fill="url(#{pattern})" pointer-events="none"/>"#
        );
    } else if c.state == JobState::Succeeded && c.undecided + c.inaccurate > 0 {
        // Decided, but some orientations are not: a dark corner (lower left).
        let k = wx.min(wy) * 0.35;
        let _ = write!(
            s,
            r##"<path class="partial" d="M{:.2},{:.2}L{:.2},{:.2}L{:.2},{:.2}Z" fill="#1a202c" pointer-events="none"/>"##,
            cx0,
            cy1,
            cx0 + k,
            cy1,
            cx0,
            cy1 - k
        );
    }
    if c.disagree {
        // The orientations disagree: a ring in the corner.
        let _ = write!(
            s,
            r##"<circle class="disagree" cx="{:.2}" cy="{:.2}" r="{:.2}" fill="#ffffff" stroke="#1a202c" stroke-width="1" pointer-events="none"/>"##,
            cx1 - wx.min(wy) * 0.18,
            cy0 + wx.min(wy) * 0.18,
            (wx.min(wy) * 0.1).clamp(1.5, 4.0)
        );
    }
    if c.marginal {
        // A stability probe decided otherwise: a diamond in the lower right corner.
        let (r, x, y) = ((wx.min(wy) * 0.14).clamp(2.0, 5.0), cx1 - wx.min(wy) * 0.2, cy1 - wx.min(wy) * 0.2);
        let _ = write!(
            s,
            r##"<path class="marginal" d="M{:.2},{:.2}l{r:.2},{r:.2}l-{r:.2},{r:.2}l-{r:.2},-{r:.2}z" fill="#1a202c" stroke="#ffffff" stroke-width="0.8" pointer-events="none"/>"##,
            x,
            y - r
        );
    }
    if c.state == JobState::Dead {
        let _ = write!(
            s,
            r##"<path d="M{:.2},{:.2}L{:.2},{:.2}M{:.2},{:.2}L{:.2},{:.2}" stroke="#c53030" stroke-width="1.5" pointer-events="none"/>"##,
            cx0 + 3.0,
            cy0 + 3.0,
            cx1 - 3.0,
            cy1 - 3.0,
            cx0 + 3.0,
            cy1 - 3.0,
            cx1 - 3.0,
            cy0 + 3.0
        );
    }
    s.push('\n');
}

/// The regime boundaries on the average panel: a bar across the φ column (row, in the
/// paper's layout) at v*, and a thin dashed line over its bracket [v_low, v_high].
fn draw_boundaries(s: &mut String, map: &Map, g: &Geometry) {
    s.push_str("<g class=\"boundaries\">");
    for b in map.boundaries.iter().filter(|b| b.b_index == 0 && b.phi_index < g.phis.len()) {
        let (pa, pb) = (g.pe[b.phi_index], g.pe[b.phi_index + 1]);
        let lv = b.v_star.log10();
        let (a, z) = (g.at(pa, lv), g.at(pb, lv));
        // 1 px in from the cell's edges.
        let d = ((z.0 - a.0).hypot(z.1 - a.1)).max(2.0);
        let (ux, uy) = ((z.0 - a.0) / d, (z.1 - a.1) / d);
        let (x1, y1, x2, y2) = (a.0 + ux, a.1 + uy, z.0 - ux, z.1 - uy);
        let pm = (pa + pb) / 2.0;
        let (lo, hi) = (g.at(pm, b.v_low.log10()), g.at(pm, b.v_high.log10()));
        let _ = write!(
            s,
            r##"<line class="boundary" data-phi="{}" data-from="{}" data-to="{}" data-v-star="{}" data-v-low="{}" data-v-high="{}" x1="{x1:.2}" x2="{x2:.2}" y1="{y1:.2}" y2="{y2:.2}" stroke="#1a202c" stroke-width="2.5" pointer-events="none"/><line x1="{:.2}" x2="{:.2}" y1="{:.2}" y2="{:.2}" stroke="#1a202c" stroke-width="1" stroke-dasharray="2 2" pointer-events="none"/>"##,
            g.phis[b.phi_index], b.from, b.to, b.v_star, b.v_low, b.v_high, lo.0, hi.0, lo.1, hi.1,
        );
    }
    s.push_str("</g>\n");
}

/// The legend: the γ ramp or the fates' colours, then only what this figure shows.
fn legend(map: &Map, u: &wire::map::Undecided, lx: f64, ly: f64, style: &Style) -> (String, f64) {
    let rule = style.rule;
    let mut s = String::new();
    let heading = match (rule, style.colour) {
        (MapRule::Gamma, MapColour::Outcome) => "outcome",
        (MapRule::Gamma, _) => "γ (largest fragment)",
        (MapRule::Fate, _) => "each body's fate",
    };
    let _ = writeln!(s, r#"<g class="legend"><text x="{lx}" y="{}" font-weight="bold">{heading}</text>"#, ly + 4.0);
    // Where the next entry goes.
    let mut y = ly + 14.0;
    match rule {
        MapRule::Gamma if style.colour == MapColour::Outcome => {
            // The classes the map has (an average's tie is "mixed").
            let has = |m: Majority| {
                map.cells.iter().any(|c| c.outcome.map(Majority::from) == Some(m))
                    || map.average.iter().any(|c| c.outcome == Some(m))
            };
            for m in [Majority::Sticking, Majority::Bouncing, Majority::Fragmentation, Majority::Mixed] {
                if has(m) {
                    let _ = write!(
                        s,
                        r#"<rect x="{lx}" y="{y:.1}" width="18" height="14" fill="{}"/><text x="{}" y="{:.1}">{}</text>"#,
                        outcome_colour(m),
                        lx + 24.0,
                        y + 11.0,
                        if m == Majority::Mixed { "mixed (orientations tie)" } else { m.name() }
                    );
                    y += 22.0;
                }
            }
        }
        MapRule::Gamma => {
            let steps = 20;
            for k in 0..steps {
                let g = 1.0 - k as f64 / (steps - 1) as f64;
                let _ = write!(
                    s,
                    r#"<rect x="{lx}" y="{:.2}" width="18" height="{:.2}" fill="{}"/>"#,
                    ly + 14.0 + k as f64 * 8.0,
                    8.3,
                    cell_colour(style.colour, g)
                );
            }
            let _ = writeln!(
                s,
                r#"<text x="{x}" y="{a}">1: sticking</text><text x="{x}" y="{b}">0.5</text><text x="{x}" y="{c}">0: fragmentation</text>"#,
                x = lx + 24.0,
                a = ly + 24.0,
                b = ly + 14.0 + 80.0 + 4.0,
                c = ly + 14.0 + 160.0
            );
            y = ly + 14.0 + 160.0 + 8.0;
        }
        MapRule::Fate => {
            // The five classes (wire::fate), and the cells without a fate recorded.
            for f in wire::Fate::ALL {
                let _ = write!(
                    s,
                    r#"<rect x="{lx}" y="{y:.1}" width="18" height="14" fill="{}"/><text x="{}" y="{:.1}">{}</text>"#,
                    fate_colour(f),
                    lx + 24.0,
                    y + 11.0,
                    f.name().replace('_', " ")
                );
                y += 22.0;
            }
            let tied = map.average.iter().any(|a| !a.fates.is_empty() && lead_fate(a).is_none());
            let unrecorded = map.cells.iter().any(|c| c.state == JobState::Succeeded && c.fate.is_none());
            for (shown, fill, words) in
                [(tied, TIED_FATE_FILL, "a tie between fates"), (unrecorded, NO_FATE_FILL, "no fate recorded")]
            {
                if shown {
                    let _ = writeln!(
                        s,
                        r#"<rect x="{lx}" y="{y:.1}" width="18" height="14" fill="{fill}"/><text x="{}" y="{:.1}">{words}</text>"#,
                        lx + 24.0,
                        y + 11.0
                    );
                    y += 22.0;
                }
            }
        }
    }
    // Below the ramp, only what this figure shows (issue 31: a finished map listed
    // running, queued and failed), one entry a line, in the documented rules' words.
    let states: std::collections::BTreeSet<JobState> = map.cells.iter().map(|c| c.state).collect();
    let bouncing = match rule {
        MapRule::Gamma => {
            map.cells.iter().any(|c| c.outcome == Some(wire::Outcome::Bouncing))
                || map.average.iter().any(|c| matches!(c.outcome, Some(Majority::Bouncing | Majority::Mixed)))
        }
        MapRule::Fate => map.cells.iter().any(|c| c.fate == Some(wire::Fate::Bouncing)),
    };
    // Each entry: its swatch at a height, and its words.
    type Swatch = Box<dyn Fn(f64) -> String>;
    let rect = move |fill: &'static str, stroke: &'static str| -> Swatch {
        Box::new(move |y| {
            format!(r#"<rect x="{lx}" y="{y:.1}" width="18" height="14" fill="{fill}" stroke="{stroke}"/>"#)
        })
    };
    let mut items: Vec<(Swatch, &str)> = Vec::new();
    if bouncing {
        items.push(match rule {
            MapRule::Gamma => (rect("url(#hatch)", "#333"), "hatched: bouncing\n(γ ≤ 0.6, γ₂ > 0.2, γ + γ₂ > 0.95)"),
            MapRule::Fate => (rect("url(#hatch)", "#333"), "hatched: bouncing\n(≤ 10 % of the projectile stays)"),
        });
    }
    let state_items: [(JobState, &'static str, &'static str, &str); 6] = [
        (JobState::Leased, "#d9d9d9", "#2b6cb0", "running"),
        (JobState::Queued, "#e8e8e8", "#bbbbbb", "queued"),
        (JobState::Waiting, "#f4f4f4", "#bbbbbb", "waiting for aggregates"),
        (JobState::Failed, "#f2f2f2", "#c53030", "failed, will retry"),
        (JobState::Dead, "#ffffff", "#c53030", "dead (×)"),
        (JobState::Cancelled, "#ffffff", "#a0a0a0", "cancelled (did not run)"),
    ];
    for (state, fill, stroke, text) in state_items {
        if states.contains(&state) {
            items.push((rect(fill, stroke), text));
        }
    }
    if map.boundaries.iter().any(|b| b.b_index == 0) {
        let sw: Swatch = Box::new(move |y| {
            format!(
                r##"<line x1="{lx}" x2="{}" y1="{:.1}" y2="{:.1}" stroke="#1a202c" stroke-width="2.5"/>"##,
                lx + 18.0,
                y + 7.0,
                y + 7.0
            )
        });
        items.push((sw, "boundary: v* (dashed: bracket)"));
    }
    if map.average.iter().any(|c| if rule == MapRule::Fate { c.fates.len() > 1 } else { c.disagree }) {
        let sw: Swatch = Box::new(move |y| {
            format!(r##"<circle cx="{}" cy="{:.1}" r="3.5" fill="#ffffff" stroke="#1a202c"/>"##, lx + 9.0, y + 7.0)
        });
        items.push((sw, "orientations disagree"));
    }
    if map.average.iter().any(|c| c.marginal) {
        let sw: Swatch = Box::new(move |y| {
            format!(
                r##"<path d="M{:.1},{:.1}l5,5l-5,5l-5,-5z" fill="#1a202c" stroke="#ffffff" stroke-width="0.8"/>"##,
                lx + 9.0,
                y + 2.0
            )
        });
        items.push((sw, "marginal (a smaller step's\nprobe decided otherwise)"));
    }
    // Cells the simulation cannot vouch for (docs/accuracy.md).
    if u.undecided > 0 {
        let sw: Swatch = Box::new(move |y| {
            format!(
                r##"<rect x="{lx}" y="{y:.1}" width="18" height="14" fill="{UNDECIDED_FILL}"/><rect x="{lx}" y="{y:.1}" width="18" height="14" fill="url(#undecided)"/>"##
            )
        });
        items.push((sw, "undecided (time limit)"));
    }
    if u.inaccurate > 0 {
        let sw: Swatch = Box::new(move |y| {
            format!(
                r##"<rect x="{lx}" y="{y:.1}" width="18" height="14" fill="{INACCURATE_FILL}"/><rect x="{lx}" y="{y:.1}" width="18" height="14" fill="url(#inaccurate)"/>"##
            )
        });
        items.push((sw, "inaccurate (energy error)"));
    }
    if u.cells_with_some > 0 {
        let sw: Swatch = Box::new(move |y| {
            format!(
                r##"<path d="M{lx},{:.1}l7,0l-7,-7z" fill="#1a202c"/><rect x="{lx}" y="{y:.1}" width="18" height="14" fill="none" stroke="#bbbbbb"/>"##,
                y + 14.0
            )
        });
        items.push((sw, "some orientations not decided"));
    }
    // An entry's second line (its rule) in smaller type below it: the legend is narrow.
    y += 18.0;
    for (swatch, text) in &items {
        let (first, rule) = text.split_once('\n').unwrap_or((text, ""));
        let _ = write!(s, r#"{}<text x="{}" y="{:.1}">{}</text>"#, swatch(y), lx + 24.0, y + 11.0, esc(first));
        if !rule.is_empty() {
            let _ = write!(s, r#"<text x="{}" y="{:.1}" font-size="10">{}</text>"#, lx + 24.0, y + 24.0, esc(rule));
            y += 14.0;
        }
        s.push('\n');
        y += 20.0;
    }
    s.push_str("</g>\n");
    (s, y)
}

/// The most pixels a PNG may have (issue 28: a map of 1025 panels at scale 8 asked for
/// a 40 GB pixmap and the allocation aborted the coordinator): 40 Mpx, a 160 MB pixmap;
/// the paper's 1008-collision map at scale 8 has 27 Mpx.
pub const MAX_PNG_PIXELS: u64 = 40_000_000;

/// Why a PNG was not made: over the pixel budget (the caller's fault: a smaller scale
/// fits), or the SVG did not render.
#[derive(Debug, PartialEq)]
pub enum PngError {
    TooLarge { width: u64, height: u64, largest_scale: f64 },
    Render(String),
}

impl std::fmt::Display for PngError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PngError::TooLarge { width, height, largest_scale } => write!(
                f,
                "scale: the PNG would be {width} × {height} pixels, over the limit of {MAX_PNG_PIXELS} pixels; \
                 the largest scale that fits is {largest_scale:.3}"
            ),
            PngError::Render(m) => write!(f, "{m}"),
        }
    }
}

/// The system's fonts, loaded once per process (they were loaded per render: tens of
/// megabytes and a directory walk each time).
fn fonts() -> std::sync::Arc<resvg::usvg::fontdb::Database> {
    static FONTS: std::sync::OnceLock<std::sync::Arc<resvg::usvg::fontdb::Database>> = std::sync::OnceLock::new();
    FONTS
        .get_or_init(|| {
            let mut db = resvg::usvg::fontdb::Database::new();
            db.load_system_fonts();
            std::sync::Arc::new(db)
        })
        .clone()
}

/// Rasterise an SVG at `scale` (2 gives print resolution for the default size), within
/// `MAX_PNG_PIXELS`, checked before the pixmap is allocated.
pub fn svg_to_png(svg: &str, scale: f32) -> Result<Vec<u8>, PngError> {
    svg_to_png_in_strips(svg, scale, STRIP_PIXELS)
}

fn svg_to_png_in_strips(svg: &str, scale: f32, strip_pixels: u64) -> Result<Vec<u8>, PngError> {
    use resvg::{tiny_skia, usvg};
    let opt = usvg::Options { fontdb: fonts(), ..Default::default() };
    let tree = usvg::Tree::from_str(svg, &opt).map_err(|e| PngError::Render(format!("svg: {e}")))?;
    let (w, h) = (tree.size().width() as f64 * scale as f64, tree.size().height() as f64 * scale as f64);
    if w.ceil() * h.ceil() > MAX_PNG_PIXELS as f64 {
        let base = tree.size().width() as f64 * tree.size().height() as f64;
        let largest_scale = (MAX_PNG_PIXELS as f64 / base).sqrt() * 0.999;
        return Err(PngError::TooLarge { width: w.ceil() as u64, height: h.ceil() as u64, largest_scale });
    }
    let size = tree.size().to_int_size().scale_by(scale).ok_or(PngError::Render("empty image".into()))?;
    let (width, height) = (size.width(), size.height());
    // Drawn in strips of at most `STRIP_PIXELS` and each strip's rows encoded as they are
    // drawn: a render holds one strip, never the whole image twice (a 40 Mpx map took
    // ~300 MB a render: the pixmap, then its unpremultiplied copy; issue 37).
    let rows = (strip_pixels / width as u64).clamp(1, height as u64) as u32;
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, width, height);
    enc.set_color(png::ColorType::Rgba);
    enc.set_depth(png::BitDepth::Eight);
    // The resolution: an SVG unit is a CSS pixel, 1/96 inch, so scale s is 96 s DPI (the
    // default scale 2: 192 DPI); a journal's 300 DPI is `?scale=3.125`.
    let ppm = (96.0 * scale as f64 / 0.0254).round() as u32;
    enc.set_pixel_dims(Some(png::PixelDimensions { xppu: ppm, yppu: ppm, unit: png::Unit::Meter }));
    let png_err = |e: png::EncodingError| PngError::Render(format!("png: {e}"));
    let mut writer = enc.write_header().map_err(png_err)?;
    let mut stream = writer.stream_writer().map_err(png_err)?;
    let mut strip = tiny_skia::Pixmap::new(width, rows).ok_or(PngError::Render("image too large".into()))?;
    let mut line = Vec::with_capacity(width as usize * 4);
    let mut y0 = 0u32;
    while y0 < height {
        let n = rows.min(height - y0);
        strip.fill(tiny_skia::Color::TRANSPARENT);
        let at = tiny_skia::Transform::from_row(scale, 0.0, 0.0, scale, 0.0, -(y0 as f32));
        resvg::render(&tree, at, &mut strip.as_mut());
        for row in strip.pixels().chunks(width as usize).take(n as usize) {
            line.clear();
            for p in row {
                let c = p.demultiply();
                line.extend_from_slice(&[c.red(), c.green(), c.blue(), c.alpha()]);
            }
            std::io::Write::write_all(&mut stream, &line).map_err(|e| PngError::Render(format!("png: {e}")))?;
        }
        y0 += n;
    }
    stream.finish().map_err(png_err)?;
    writer.finish().map_err(png_err)?;
    Ok(out)
}

/// The figure as PDF (issue 43): vector, its text as text in the fonts the PNG uses,
/// embedded as subsets; one SVG unit (a CSS pixel, 1/96 inch) is 1/96 inch on the page.
pub fn svg_to_pdf(svg: &str) -> Result<Vec<u8>, String> {
    use resvg::usvg;
    let opt = usvg::Options { fontdb: fonts(), ..Default::default() };
    let tree = usvg::Tree::from_str(svg, &opt).map_err(|e| format!("svg: {e}"))?;
    svg2pdf::to_pdf(&tree, svg2pdf::ConversionOptions::default(), svg2pdf::PageOptions { dpi: 96.0 })
        .map_err(|e| format!("pdf: {e}"))
}

/// What a figure of a sweep over sizes shows: one size pair, or each as a panel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Sizes {
    One(usize),
    All,
}

impl Sizes {
    /// `size` as the API and `plot --size` take it: a size pair's index (0 first; none:
    /// 0) or `all`; an error names the field and what it may be.
    pub fn parse(text: Option<&str>, map: &Map) -> Result<Sizes, String> {
        let last = map.size_pairs.len().max(1) - 1;
        match text.map(str::trim) {
            None | Some("") => Ok(Sizes::One(0)),
            Some("all") => Ok(Sizes::All),
            Some(t) => match t.parse::<usize>() {
                Ok(k) if k <= last => Ok(Sizes::One(k)),
                _ => Err(format!("size: must be all or a size pair's index in [0, {last}], got {t:?}")),
            },
        }
    }
}

/// The most pixels of a PNG drawn at a time (4 Mpx: 16 MB).
const STRIP_PIXELS: u64 = 4_000_000;

#[cfg(test)]
mod tests {
    use super::*;
    use wire::map::MapCell;
    use wire::Outcome;

    fn map() -> Map {
        let cell = |job_id, phi_index, v_index, state, g: Option<(f64, f64)>, outcome| MapCell {
            job_id,
            size_index: 0,
            phi_index,
            v_index,
            b_index: 0,
            orientation_index: 0,
            filling_factor: None,
            velocity_m_s: None,
            state,
            gamma: g.map(|g| g.0),
            gamma2: g.map(|g| g.1),
            outcome,
            restitution: None,
            energy_error_rel: None,
            dt_s: None,
            level: 0,
            span: 1,
            masses: Default::default(),
            fate: None,
            accretion_efficiency: None,
            delta_phi: None,
            delta_phi_gyration: None,
            probe_of: None,
        };
        let cells = vec![
            cell(1, 0, 0, JobState::Succeeded, Some((1.0, 0.0)), Some(Outcome::Sticking)),
            cell(2, 1, 0, JobState::Succeeded, Some((0.5, 0.49)), Some(Outcome::Bouncing)),
            cell(3, 0, 2, JobState::Succeeded, Some((0.05, 0.03)), Some(Outcome::Fragmentation)),
            cell(4, 1, 2, JobState::Leased, None, None),
            cell(5, 1, 1, JobState::Dead, None, None),
        ];
        Map::new(1, (vec![0.3, 0.4], vec![0.1, 1.0, 10.0], vec![0.0]), 1, cells)
    }

    /// sRGB `#rrggbb` as seen with deuteranopia or protanopia (Machado, Oliveira & Fernandes
    /// 2009, severity 1, applied in linear RGB), back in sRGB 0–255.
    fn seen_with(hex: &str, m: [[f64; 3]; 3]) -> [f64; 3] {
        let c = |i: usize| u8::from_str_radix(&hex[1 + 2 * i..3 + 2 * i], 16).unwrap() as f64 / 255.0;
        let lin = |v: f64| if v <= 0.04045 { v / 12.92 } else { ((v + 0.055) / 1.055).powf(2.4) };
        let enc = |v: f64| {
            let v = v.clamp(0.0, 1.0);
            255.0 * if v <= 0.0031308 { 12.92 * v } else { 1.055 * v.powf(1.0 / 2.4) - 0.055 }
        };
        let l = [lin(c(0)), lin(c(1)), lin(c(2))];
        let row = |r: [f64; 3]| enc(r[0] * l[0] + r[1] * l[1] + r[2] * l[2]);
        [row(m[0]), row(m[1]), row(m[2])]
    }

    /// Issue 43: the paper's ramp runs green (γ 1) → yellow (0.5) → red (0).
    #[test]
    fn the_paper_ramp_runs_green_yellow_red() {
        let rgb = |hex: &str| {
            let c = |i: usize| u8::from_str_radix(&hex[1 + 2 * i..3 + 2 * i], 16).unwrap() as i32;
            (c(0), c(1), c(2))
        };
        let (r, g, b) = rgb(&gamma_colour(1.0));
        assert!(g > r + 80 && g > b + 50, "γ 1 is green: {r} {g} {b}");
        let (r, g, b) = rgb(&gamma_colour(0.5));
        assert!(r > 200 && g > 200 && b < 150, "γ 0.5 is yellow: {r} {g} {b}");
        let (r, g, b) = rgb(&gamma_colour(0.0));
        assert!(r > g + 120 && r > b + 100, "γ 0 is red: {r} {g} {b}");
        assert_eq!(gamma_colour(7.0), gamma_colour(1.0));
        assert_eq!(gamma_colour(f64::NAN), gamma_colour(0.0));
        // Red falls and green rises along the ramp from 0.5 to 1 and 0 to 0.5.
        let reds: Vec<i32> = (10..=20).map(|k| rgb(&gamma_colour(k as f64 / 20.0)).0).collect();
        assert!(reds.windows(2).all(|w| w[1] <= w[0]), "{reds:?}");
        let greens: Vec<i32> = (0..=10).map(|k| rgb(&gamma_colour(k as f64 / 20.0)).1).collect();
        assert!(greens.windows(2).all(|w| w[1] >= w[0]), "{greens:?}");
    }

    #[test]
    fn viridis_runs_lighter_with_gamma() {
        assert_eq!(viridis(0.0), "#440154");
        assert_eq!(viridis(0.5), "#21918c");
        assert_eq!(viridis(1.0), "#fde725");
        // Issue 31: lighter with γ all the way (a greyscale print keeps the order), and
        // a γ 0.45 fragmentation apart from sticking and from the grey undecided cells.
        let l: Vec<f64> = (0..=20).map(|k| grey(&viridis(k as f64 / 20.0))).collect();
        assert!(l.windows(2).all(|w| w[1] > w[0]), "{l:?}");
        assert!(grey(&viridis(1.0)) - grey(&viridis(0.45)) > 80.0);
        assert!((grey(&viridis(0.45)) - grey(UNDECIDED_FILL)).abs() > 60.0);
    }

    /// Issue 43: the outcome colours stay apart in greyscale (≥ 40 of 255 in luminance)
    /// and for deuteranopes and protanopes (≥ 60 apart in RGB as they see them).
    #[test]
    fn outcome_colours_survive_greyscale_and_colour_blindness() {
        const DEUTERANOPIA: [[f64; 3]; 3] =
            [[0.367322, 0.860646, -0.227968], [0.280085, 0.672501, 0.047413], [-0.011820, 0.042940, 0.968881]];
        const PROTANOPIA: [[f64; 3]; 3] =
            [[0.152286, 1.052583, -0.204868], [0.114503, 0.786281, 0.099216], [-0.003882, -0.048116, 1.051998]];
        let classes = [Majority::Sticking, Majority::Bouncing, Majority::Fragmentation, Majority::Mixed];
        for (k, a) in classes.iter().enumerate() {
            for b in &classes[k + 1..] {
                let (ca, cb) = (outcome_colour(*a), outcome_colour(*b));
                let dl = (grey(ca) - grey(cb)).abs();
                assert!(dl >= 40.0, "{a} and {b} in grey: {dl:.0} apart");
                for (name, m) in [("deuteranopia", DEUTERANOPIA), ("protanopia", PROTANOPIA)] {
                    let (x, y) = (seen_with(ca, m), seen_with(cb, m));
                    let d = ((x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2) + (x[2] - y[2]).powi(2)).sqrt();
                    assert!(d >= 60.0, "{a} and {b} with {name}: {d:.0} apart");
                }
            }
        }
        // Apart from the (light grey) cells not yet finished, too: in lightness, or (the
        // light yellow of bouncing) by the hatching the class always has.
        for m in classes {
            let apart = (grey(outcome_colour(m)) - grey("#e8e8e8")).abs() >= 20.0;
            assert!(apart || hatched_by_gamma(m, false), "{m}");
        }
    }

    #[test]
    fn the_map_has_one_cell_per_entry_hatching_for_bouncing_and_states() {
        let svg = map_svg(&map(), "test & map", true);
        assert_eq!(svg.matches(r#"class="cell""#).count(), 5);
        assert_eq!(svg.matches(r#"fill="url(#hatch)" pointer-events"#).count(), 1, "one bouncing cell");
        assert!(svg.contains(&gamma_colour(1.0)) && svg.contains(&gamma_colour(0.05)));
        assert!(svg.contains("test &amp; map"));
        assert!(svg.contains(r#"data-state="leased""#) && svg.contains(r#"stroke-dasharray="4 2""#));
        // The paper's layout: higher velocity to the right (log axis along x), higher φ
        // up; the transpose: higher velocity higher up.
        let at = |svg: &str, needle: &str, attr: &str| -> f64 {
            let k = svg.find(needle).unwrap();
            let r = svg[..k].rfind("<rect").unwrap();
            let y0 = svg[r..].find(&format!(" {attr}=\"")).unwrap() + r + attr.len() + 3;
            svg[y0..].split('"').next().unwrap().parse().unwrap()
        };
        let (frag, stick, bounce) =
            (r#"data-outcome="fragmentation""#, r#"data-outcome="sticking""#, r#"data-outcome="bouncing""#);
        assert!(at(&svg, frag, "x") > at(&svg, stick, "x"), "v along x");
        assert!(at(&svg, bounce, "y") < at(&svg, stick, "y"), "φ 0.4 above φ 0.3");
        let t = map_svg_styled(&map(), "t", true, &Style { layout: MapLayout::Transposed, ..Style::default() });
        assert!(at(&t, frag, "y") < at(&t, stick, "y"), "v up y");
        assert!(at(&t, bounce, "x") > at(&t, stick, "x"), "φ along x");
        assert!(svg.contains("collision velocity v (m/s, log)") && t.contains("collision velocity v (m/s, log)"));
        // The average cells say how many orientations gave which outcome, with the interval.
        assert!(svg.contains(r#"data-counts="1 of 1: 1 sticking (p 1.00, 95 % 0.21–1.00)""#), "{svg}");
        let plain = map_svg(&map(), "t", false);
        assert!(!plain.contains("data-job"));
    }

    /// A finished map of the paper's kind (12 φ × 28 log v, sticking at low v, bouncing
    /// at high φ and low v, fragmentation at high v): ticks at decades and round φ, a
    /// legend of only what it shows in the documented rules' words. With
    /// `BOUNCEMAP_FIGURE_OUT=DIR` it writes the figure there as SVG and PNG, to look at.
    #[test]
    fn a_finished_maps_figure_has_decade_ticks_and_a_legend_of_what_it_shows() {
        let phis: Vec<f64> = (0..12).map(|k| 0.35 + 0.03 * k as f64).collect();
        let vels: Vec<f64> = (0..28).map(|k| 0.01 * 10f64.powf(k as f64 * 3.3 / 27.0)).collect();
        let mut cells = Vec::new();
        for (i, phi) in phis.iter().enumerate() {
            for (j, v) in vels.iter().enumerate() {
                let (g, g2, o) = if *v > 5.0 {
                    (0.3, 0.1, Outcome::Fragmentation)
                } else if *phi > 0.55 && *v < 0.5 {
                    (0.55, 0.43, Outcome::Bouncing)
                } else {
                    (1.0, 0.0, Outcome::Sticking)
                };
                cells.push(MapCell::finished((i * 28 + j) as i64, (i, j, 0), g, g2, o));
            }
        }
        let m = Map::new(1, (phis, vels, vec![0.0]), 1, cells);
        let svg = map_svg(&m, "paper-like map", false);
        let legend = &svg[svg.find(r#"class="legend""#).unwrap()..];
        for absent in ["running", "queued", "waiting", "failed", "dead", "undecided", "inaccurate"] {
            assert!(!legend.contains(absent), "a finished, decided map's legend lists {absent}");
        }
        assert!(
            legend.contains(">hatched: bouncing<") && legend.contains(">(γ ≤ 0.6, γ₂ &gt; 0.2, γ + γ₂ &gt; 0.95)<"),
            "{legend}"
        );
        // v from 0.01 to 20 m/s: decades 0.01, 0.1, 1, 10 labelled; φ at round values.
        for tick in [">0.01<", ">0.1<", ">1<", ">10<", ">0.40<", ">0.50<", ">0.60<"] {
            assert!(
                svg.contains(&format!("text-anchor=\"end\"{tick}"))
                    || svg.contains(&format!("text-anchor=\"middle\"{tick}")),
                "{tick}"
            );
        }
        assert!(!svg.contains(">0.193<") && !svg.contains(">0.373<"), "no ticks at cell centres");
        if let Ok(dir) = std::env::var("BOUNCEMAP_FIGURE_OUT") {
            std::fs::write(format!("{dir}/map.svg"), &svg).unwrap();
            std::fs::write(format!("{dir}/map.png"), svg_to_png(&svg, 1.5).unwrap()).unwrap();
        }
        // Issue 31: a long title (the centres-φ view's) fits in the figure; issue 43: by
        // wrapping, not by widening the canvas (which left two thirds of it empty).
        let long = "CPE 10 µm, head-on, aligned (bouncemap bench map): φ measured by centres, \
                    a name as long as a user may give one, and longer again to wrap twice";
        let svg_long = map_svg(&m, long, false);
        let dim = |svg: &str, a: &str| -> f64 {
            svg.split(&format!("{a}=\"")).nth(1).unwrap().split('"').next().unwrap().parse().unwrap()
        };
        let width = dim(&svg_long, "width");
        assert_eq!(width, dim(&svg, "width"), "the canvas is as wide as the panels and the legend");
        let lines: Vec<&str> = svg_long.split(r#"class="heading""#).skip(1).collect();
        assert!(lines.len() >= 2, "{}", lines.len());
        for l in &lines {
            let text = &l[l.find('>').unwrap() + 1..l.find("</text>").unwrap()];
            assert!(MARGIN_L + title_width(text) <= width, "{text}");
        }
        // title=short: one line; none: no heading and no summary line, and a lower canvas.
        let short = map_svg_styled(&m, long, false, &Style { title: MapTitle::Short, ..Style::default() });
        assert_eq!(short.matches(r#"class="heading""#).count(), 1);
        assert!(short.contains('…') && !short.contains("undecided-summary"));
        let none = map_svg_styled(&m, long, false, &Style { title: MapTitle::None, ..Style::default() });
        assert!(!none.contains(r#"class="heading""#) && !none.contains("undecided-summary"));
        assert!(none.contains(&format!("<title>{}</title>", esc(long))), "the accessible name stays");
        assert!(dim(&none, "height") < dim(&short, "height") && dim(&short, "height") < dim(&svg_long, "height"));
        // Tight: the lowest thing drawn (the x axis' name, or the legend) is near the bottom.
        let h = dim(&none, "height");
        let lowest = none
            .split(" y=\"")
            .skip(1)
            .filter_map(|t| t.split('"').next().unwrap().parse::<f64>().ok())
            .fold(0.0, f64::max);
        assert!(h - lowest < 30.0, "{h} {lowest}");
        if let Ok(dir) = std::env::var("BOUNCEMAP_FIGURE_OUT") {
            std::fs::write(format!("{dir}/map-long-title.png"), svg_to_png(&svg_long, 1.0).unwrap()).unwrap();
        }
        // A map still running lists the states it has.
        let running = map_svg(&map(), "t", false);
        let legend = &running[running.find(r#"class="legend""#).unwrap()..];
        assert!(legend.contains("running") && legend.contains("dead (×)") && !legend.contains("queued"), "{legend}");
    }

    /// A PNG over the pixel budget is refused before its pixmap exists, naming the
    /// largest scale that fits (which does).
    #[test]
    fn a_png_over_the_pixel_budget_is_refused_with_the_scale_that_fits() {
        let svg = r#"<svg xmlns="http://www.w3.org/2000/svg" width="2000" height="1000"></svg>"#;
        let Err(PngError::TooLarge { width, height, largest_scale }) = svg_to_png(svg, 8.0) else {
            panic!("a 128 Mpx image was not refused")
        };
        assert_eq!((width, height), (16_000, 8_000));
        let fits = (2000.0 * largest_scale).ceil() * (1000.0 * largest_scale).ceil();
        assert!(fits <= MAX_PNG_PIXELS as f64 && fits > 0.99 * MAX_PNG_PIXELS as f64, "{largest_scale}");
        let e = svg_to_png(svg, 8.0).unwrap_err().to_string();
        assert!(
            e.contains("over the limit of 40000000 pixels") && e.contains("largest scale that fits is 4.46"),
            "{e}"
        );
        assert!(svg_to_png(svg, 1.0).is_ok());
    }

    /// Issue 28, 1: 1024 orientations draw the average and 15 orientation panels, and
    /// say so; the figure stays the size of 16 panels.
    /// Issue 38: the same cells coloured by each body's fate. A 6-on-12 µm cell whose
    /// projectile bounces off (γ 0.91: "sticking" by the γ rule) is drawn in bouncing's
    /// colour and hatched; the legend lists the fates; the tooltip gives their shares.
    #[test]
    fn the_fate_rule_draws_a_projectile_that_bounces_off_as_bouncing() {
        let cell = |id: i64, o: usize, fate: wire::Fate| MapCell {
            fate: Some(fate),
            accretion_efficiency: Some(0.0),
            delta_phi: Some(0.001),
            ..MapCell::finished(id, (0, 0, o), 0.91, 0.09, Outcome::Sticking)
        };
        let cells =
            vec![cell(1, 0, wire::Fate::Bouncing), cell(2, 1, wire::Fate::Bouncing), cell(3, 2, wire::Fate::Sticking)];
        let m = Map::new(1, (vec![0.4], vec![0.4], vec![0.0]), 3, cells);
        let by_gamma = map_svg(&m, "t", true);
        let by_fate = map_svg_styled(&m, "t", true, &Style { rule: MapRule::Fate, ..Style::default() });
        let avg = |svg: &str| {
            let panel = svg.split(r#"<g class="panel" data-orientation="avg">"#).nth(1).unwrap();
            panel[..panel.find("</g>").unwrap()].to_string()
        };
        // γ: the paper's colour of 0.91, no hatch; fate: bouncing's colour, hatched.
        assert!(avg(&by_gamma).contains(&format!(r#"fill="{}""#, gamma_colour(0.91))));
        assert!(!avg(&by_gamma).contains("url(#hatch)"));
        let fate_avg = avg(&by_fate);
        assert!(fate_avg.contains(&format!(r#"fill="{}""#, fate_colour(wire::Fate::Bouncing))), "{fate_avg}");
        assert!(fate_avg.contains("url(#hatch)"));
        assert!(fate_avg.contains(r#"data-fate="bouncing""#));
        assert!(by_fate.contains("fates: 1 sticking (p 0.33, 95 % 0.06–0.79), 2 bouncing (p 0.67"), "{by_fate}");
        assert!(by_fate.contains("each body's fate") && by_fate.contains(">mass transfer<"));
        assert!(!by_gamma.contains("each body's fate"));
        // The third orientation's own panel is sticking's colour.
        assert!(by_fate.contains(&format!(r#"fill="{}""#, fate_colour(wire::Fate::Sticking))));
        assert!(svg_to_png(&by_fate, 1.0).is_ok());
    }

    /// Issue 43: a sweep over sizes as one figure of panels on shared axes (tick labels
    /// and axis names on the left column and the lowest row only), in cm/s on request, as
    /// PDF with its font embedded. With `BOUNCEMAP_FIGURE_OUT=DIR` it writes the figures
    /// there (SVG, PNG and PDF), to look at.
    #[test]
    fn a_sweep_over_sizes_is_one_figure_of_panels_on_shared_axes() {
        let (phis, vels) = (vec![0.3, 0.4, 0.5], vec![0.1, 1.0, 10.0, 30.0]);
        let mut cells = Vec::new();
        for size in 0..5 {
            for i in 0..3 {
                for j in 0..4 {
                    let (g, g2, o) = if j + size >= 5 {
                        (0.2, 0.1, Outcome::Fragmentation)
                    } else if i == 2 && j == 0 {
                        (0.5, 0.49, Outcome::Bouncing)
                    } else {
                        (1.0, 0.0, Outcome::Sticking)
                    };
                    let id = (size * 12 + i * 4 + j) as i64;
                    cells.push(MapCell { size_index: size, ..MapCell::finished(id, (i, j, 0), g, g2, o) });
                }
            }
        }
        let mut m = Map::new(1, (phis, vels, vec![0.0]), 1, cells);
        m.size_pairs = vec![[6.0, 6.0], [6.0, 10.0], [10.0, 10.0], [10.0, 20.0], [20.0, 20.0]];
        let style = Style { units: Units::Cgs, ..Style::default() };
        let svg = sizes_svg(&m, "sweep 1: five size pairs", false, &style);
        assert_eq!(svg.matches(r#"<g class="panel""#).count(), 5);
        assert!(svg.contains(">0: 6 µm on 6 µm<") && svg.contains(">4: 20 µm on 20 µm<"));
        // 5 panels, 4 a row: φ named on the left of each row (2), v below the lowest panel
        // of each column (4: panel 4 under panel 0, and panels 1–3 with none under them).
        assert_eq!(svg.matches("filling factor φ (outer)").count(), 2);
        assert_eq!(svg.matches("collision velocity v (cm/s, log)").count(), 4);
        // cm/s: 1 m/s is the tick 100; the tooltips say cm/s.
        assert!(svg.contains("text-anchor=\"middle\">100<") && svg.contains("v = 1000 cm/s"), "{svg}");
        // Each panel is its own size pair's cells: the fragmentation moves to lower v with
        // the size (the synthetic map above), so the panels differ.
        let panels: Vec<&str> = svg.split(r#"<g class="panel""#).skip(1).collect();
        let frag = |p: &str| p.matches(&format!(r#"fill="{}""#, gamma_colour(0.2))).count();
        assert_eq!(panels.iter().map(|p| frag(p)).collect::<Vec<_>>(), vec![0, 0, 3, 6, 9]);
        let pdf = svg_to_pdf(&svg).unwrap();
        assert!(pdf.starts_with(b"%PDF-"));
        let text = String::from_utf8_lossy(&pdf);
        assert!(text.contains("/FontFile2") || text.contains("/FontFile3"), "the font is embedded");
        assert!(!text.contains("/Subtype /Image"), "vector: no raster image");
        // Orientations: the same sharing.
        let o = map_svg_styled(&m.of_size(0), "t", false, &Style { layout: MapLayout::Transposed, ..style });
        assert!(o.contains("collision velocity v (cm/s, log)"));
        if let Ok(dir) = std::env::var("BOUNCEMAP_FIGURE_OUT") {
            std::fs::write(format!("{dir}/sizes.svg"), &svg).unwrap();
            std::fs::write(format!("{dir}/sizes.png"), svg_to_png(&svg, 1.0).unwrap()).unwrap();
            std::fs::write(format!("{dir}/sizes.pdf"), &pdf).unwrap();
            let outcome = Style { colour: MapColour::Outcome, title: MapTitle::None, ..Style::default() };
            let svg = sizes_svg(&m, "t", false, &outcome);
            std::fs::write(format!("{dir}/sizes-outcome.png"), svg_to_png(&svg, 1.0).unwrap()).unwrap();
        }
    }

    /// `size` as the API and `plot --size` take it.
    #[test]
    fn sizes_parse_an_index_or_all_and_name_the_range() {
        let mut m = map();
        assert_eq!(Sizes::parse(None, &m), Ok(Sizes::One(0)));
        assert_eq!(Sizes::parse(Some("0"), &m), Ok(Sizes::One(0)));
        assert_eq!(Sizes::parse(Some("all"), &m), Ok(Sizes::All));
        m.size_pairs = vec![[6.0, 6.0], [6.0, 8.0]];
        assert_eq!(Sizes::parse(Some("1"), &m), Ok(Sizes::One(1)));
        assert_eq!(
            Sizes::parse(Some("2"), &m),
            Err("size: must be all or a size pair's index in [0, 1], got \"2\"".into())
        );
        assert!(Sizes::parse(Some("-1"), &m).is_err() && Sizes::parse(Some("al"), &m).is_err());
    }

    /// Issue 43: a cancelled sweep's figure says so in its title, with what finished, and
    /// its legend names the cells that did not run.
    #[test]
    fn a_cancelled_maps_title_says_what_finished() {
        let mut m = map();
        m.cells[3].state = JobState::Cancelled;
        m.cells[4].state = JobState::Cancelled;
        let svg = map_svg(&m, "sweep 3: x", false);
        assert!(svg.contains("sweep 3: x — cancelled: 3 of 5 collisions finished"), "{svg}");
        assert!(svg.contains(">cancelled (did not run)<"));
        assert!(!map_svg(&map(), "sweep 3: x", false).contains("cancelled"));
    }

    #[test]
    fn a_map_of_many_orientations_draws_a_bounded_number_of_panels() {
        let cells: Vec<MapCell> =
            (0..1024).map(|o| MapCell::finished(o as i64, (0, 0, o), 0.9, 0.0, Outcome::Sticking)).collect();
        let m = Map::new(1, (vec![0.3], vec![1.0], vec![0.0]), 1024, cells);
        let svg = map_svg(&m, "many", false);
        assert_eq!(svg.matches(r#"<g class="panel""#).count(), 16);
        assert!(svg.contains("average over all 1024 orientations (15 drawn)"));
        let height: f64 = svg.split("height=\"").nth(1).unwrap().split('"').next().unwrap().parse().unwrap();
        assert!(height < 2000.0, "{height}");
        assert!(svg_to_png(&svg, 2.0).is_ok());
    }

    #[test]
    fn png_is_a_png_of_twice_the_size() {
        let svg = map_svg(&map(), "t", false);
        let png = svg_to_png(&svg, 2.0).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        let w = u32::from_be_bytes(png[16..20].try_into().unwrap());
        let width: f64 = svg.split("width=\"").nth(1).unwrap().split('"').next().unwrap().parse().unwrap();
        assert_eq!(w as f64, (2.0 * width).round());
        // Issue 31: its resolution stated: 192 DPI at scale 2 (7559 px/m), a valid chunk.
        let phys = png.windows(4).position(|c| c == b"pHYs").expect("a pHYs chunk");
        assert_eq!(u32::from_be_bytes(png[phys + 4..phys + 8].try_into().unwrap()), 7559);
        assert_eq!(png[phys + 12], 1, "per metre");
        let mut crc = flate2::Crc::new();
        crc.update(&png[phys..phys + 13]);
        assert_eq!(u32::from_be_bytes(png[phys + 13..phys + 17].try_into().unwrap()), crc.sum());
        let decoded = resvg::tiny_skia::Pixmap::decode_png(&png).expect("still a PNG a decoder reads");
        assert_eq!(decoded.width(), w);
    }

    /// Drawn in strips, the picture is the one drawn whole: no seam, no row lost. (Not
    /// bit for bit: an anti-aliased edge's coverage comes out up to 48 of 255 apart in
    /// 0.07 % of the bytes, the rasteriser's fixed point meeting other coordinates; a
    /// seam or a lost row would differ in whole rows.)
    #[test]
    fn a_png_drawn_in_strips_is_the_png_drawn_whole() {
        let svg = map_svg(&map(), "t", false);
        let whole = svg_to_png_in_strips(&svg, 1.5, u64::MAX).unwrap();
        let w = u32::from_be_bytes(whole[16..20].try_into().unwrap()) as u64;
        let strips = svg_to_png_in_strips(&svg, 1.5, 7 * w).unwrap();
        let (a, b) = (
            resvg::tiny_skia::Pixmap::decode_png(&whole).unwrap(),
            resvg::tiny_skia::Pixmap::decode_png(&strips).unwrap(),
        );
        assert_eq!((a.width(), a.height()), (b.width(), b.height()));
        assert!(a.height() > 70, "many strips of 7 rows: {}", a.height());
        let diff: Vec<(usize, u8)> = a
            .data()
            .iter()
            .zip(b.data())
            .enumerate()
            .filter(|(_, (x, y))| x != y)
            .map(|(k, (x, y))| (k / 4 / a.width() as usize, x.abs_diff(*y)))
            .collect();
        let most = diff.iter().map(|d| d.1).max().unwrap_or(0);
        let share = diff.len() as f64 / a.data().len() as f64;
        assert!(share < 2e-3 && most <= 64, "{} bytes differ ({share:.2e}), by at most {most}", diff.len());
        // No row is drawn differently as a whole.
        let mut per_row = std::collections::BTreeMap::<usize, usize>::new();
        for (row, _) in &diff {
            *per_row.entry(*row).or_default() += 1;
        }
        let widest = per_row.values().max().copied().unwrap_or(0);
        assert!(widest < a.width() as usize / 4, "a row with {widest} of {} bytes differing", a.width() * 4);
        assert!(a.pixels().iter().any(|p| p.alpha() > 0), "something is drawn");
    }

    /// A boundary bar on the average panel where the outcome changes along v, with its
    /// bracket; a ring where the orientations disagree; the legend names both.
    #[test]
    fn boundaries_and_disagreeing_cells_are_drawn() {
        let cell = |job_id, v_index, orientation_index, outcome| {
            MapCell::finished(job_id, (0, v_index, orientation_index), 1.0, 0.0, outcome)
        };
        let cells = vec![
            cell(1, 0, 0, Outcome::Sticking),
            cell(2, 0, 1, Outcome::Sticking),
            cell(3, 1, 0, Outcome::Fragmentation),
            cell(4, 1, 1, Outcome::Sticking),
            cell(5, 2, 0, Outcome::Fragmentation),
            cell(6, 2, 1, Outcome::Fragmentation),
        ];
        let map = Map::new(1, (vec![0.4], vec![0.1, 1.0, 10.0], vec![0.0]), 2, cells);
        let svg = map_svg(&map, "t", true);
        // The tie at 1 m/s is stepped over: one boundary, sticking to fragmentation.
        assert_eq!(svg.matches(r#"class="boundary""#).count(), 1, "{svg}");
        assert!(svg.contains(r#"data-from="sticking" data-to="fragmentation""#), "{svg}");
        let v_star: f64 = svg.split(r#"data-v-star=""#).nth(1).unwrap().split('"').next().unwrap().parse().unwrap();
        assert!((v_star - 1.0).abs() < 1e-12, "the geometric mean of 0.1 and 10: {v_star}");
        assert_eq!(svg.matches(r#"class="disagree""#).count(), 1);
        assert!(svg.contains("boundary: v*") && svg.contains("orientations disagree"));
    }

    /// Issue 38, 3: a cell whose stability probe decided otherwise is marked marginal (a
    /// diamond, the legend, the tooltip); a probe that agreed marks nothing; the
    /// orientation panels draw the collisions as first run, not their probes.
    #[test]
    fn a_cell_whose_probe_disagrees_is_drawn_marginal() {
        let cell = |job_id, v_index, orientation_index, outcome, probe_of| MapCell {
            probe_of,
            ..MapCell::finished(job_id, (0, v_index, orientation_index), 1.0, 0.0, outcome)
        };
        let cells = vec![
            cell(1, 0, 0, Outcome::Sticking, None),
            cell(2, 0, 1, Outcome::Sticking, None),
            cell(3, 1, 0, Outcome::Sticking, None),
            cell(4, 1, 1, Outcome::Bouncing, None),
            cell(5, 0, 0, Outcome::Sticking, Some(1)),
            cell(6, 1, 0, Outcome::Bouncing, Some(3)),
        ];
        let map = Map::new(1, (vec![0.4], vec![0.1, 1.0], vec![0.0]), 2, cells);
        let (low, high) = (&map.average[0], &map.average[1]);
        assert_eq!((low.probes, low.marginal, low.of), (1, false, 3));
        assert_eq!((high.probes, high.marginal, high.of), (1, true, 3));
        assert_eq!(high.outcomes[&Outcome::Bouncing].count, 2, "the probe is a sample of the cell");
        let svg = map_svg(&map, "t", true);
        assert_eq!(svg.matches(r#"class="marginal""#).count(), 1, "{svg}");
        assert!(svg.contains(">marginal (a smaller step's<"), "{svg}");
        // Every legend line fits the canvas (the long ones run on a second line): at
        // most 0.6 em a character, DejaVu Sans' widest common letters.
        let width: f64 = svg.split("width=\"").nth(1).unwrap().split('"').next().unwrap().parse().unwrap();
        let legend = &svg[svg.find(r#"class="legend""#).unwrap()..];
        for t in legend.split("<text ").skip(1) {
            let x: f64 = t.split("x=\"").nth(1).unwrap().split('"').next().unwrap().parse().unwrap();
            let size = if t.contains(r#"font-size="10""#) { 10.0 } else { 12.0 };
            let text = t[t.find('>').unwrap() + 1..t.find("</text>").unwrap()]
                .replace("&gt;", ">")
                .replace("&lt;", "<")
                .replace("&amp;", "&")
                .replace("&quot;", "\"");
            let w = 0.6 * size * text.chars().count() as f64;
            assert!(x + w <= width, "{text:?}: {x} + {w} > {width}");
        }
        assert!(svg.contains("marginal: a stability probe decided otherwise (1 probe(s)"));
        assert!(svg.contains("1 stability probe(s) agreed"));
        let orientation = |o: &str| {
            let panel = svg.split(&format!(r#"<g class="panel" data-orientation="{o}">"#)).nth(1).unwrap();
            panel[..panel.find("</g>").unwrap()].to_string()
        };
        let first = orientation("0");
        assert!(first.contains(r#"data-job="1""#) && !first.contains(r#"data-job="5""#), "{first}");
    }

    /// Undecided and inaccurate cells are drawn apart from every outcome (their own fill
    /// and pattern, in the legend), a decided cell with some of them gets a dark corner,
    /// the hover names the counts, the error and the step, and one line under the title
    /// says how much of the map is not decided.
    #[test]
    fn undecided_and_inaccurate_cells_are_drawn_apart_and_counted() {
        let cell = |job_id, v_index, orientation_index, outcome, err: f64| MapCell {
            energy_error_rel: Some(err),
            dt_s: Some(3e-10),
            ..MapCell::finished(job_id, (0, v_index, orientation_index), 0.9, 0.05, outcome)
        };
        let cells = vec![
            cell(1, 0, 0, Outcome::Undecided, 0.01),
            cell(2, 0, 1, Outcome::Undecided, 0.01),
            cell(3, 1, 0, Outcome::Inaccurate, 4.21),
            cell(4, 1, 1, Outcome::Inaccurate, 1.51),
            cell(5, 2, 0, Outcome::Sticking, 0.02),
            cell(6, 2, 1, Outcome::Undecided, 0.01),
        ];
        let map = Map::new(1, (vec![0.4], vec![0.1, 1.0, 10.0], vec![0.0]), 2, cells);
        let svg = map_svg(&map, "t", true);
        // The average panel (one undecided, one inaccurate cell) and the two orientation
        // panels (1 + 2 undecided, 1 + 1 inaccurate).
        assert_eq!(svg.matches(r#"class="undecided" x="#).count(), 4, "{svg}");
        assert_eq!(svg.matches(r#"class="inaccurate" x="#).count(), 3);
        assert_eq!(svg.matches(r#"class="partial""#).count(), 1, "the 10 m/s average: 1 sticking, 1 undecided");
        assert!(
            svg.contains(&format!(r#"fill="{UNDECIDED_FILL}""#))
                && svg.contains(&format!(r#"fill="{INACCURATE_FILL}""#))
        );
        assert!(svg.contains("2 inaccurate (energy error over the tolerance)"), "{svg}");
        assert!(svg.contains("energy error ≤ 4.21e0"), "{svg}");
        assert!(svg.contains(r#"data-max-error="4.21""#));
        assert!(
            svg.contains("not decided: 2 of 3 cells, 1 more in part (3 undecided, 2 inaccurate collisions)"),
            "{svg}"
        );
        assert!(svg.contains("undecided (time limit)") && svg.contains("inaccurate (energy error)"));
        // No boundary comes from these cells.
        assert_eq!(svg.matches(r#"class="boundary""#).count(), 0);
    }
}
