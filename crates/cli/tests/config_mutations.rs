//! Every number in every shipped scene, set to −1, 0, NaN, ±inf and 1e12, and
//! every enum set to a variant that does not exist, run through `sim` with a
//! 0.5 s time limit: either a clean run (exit 0), or exit 2 with a short error
//! that names the file and the field — never a panic, a hang or exit 1.
//!
//! A scene is loaded with all its defaults and written back as compact RON
//! (`ron::to_string`), so the mutations reach every field, not only those the
//! file spells out; a small scanner of that text finds each leaf's field path
//! in the notation errors use (`planner.body_spheres[2].radius`,
//! `obstacles[0].shape.Box.half_extents[1]`). Long lists are sampled at their
//! first and last element, and a mutation of a section that several scenes
//! share unchanged (the default gaze, say) runs once.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use sightline_scene::Scene;

/// How long one mutated scene may take in `sim` (a 0.5 s episode takes well under this).
const TIMEOUT: Duration = Duration::from_secs(120);

/// What a scanned leaf is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Leaf {
    Float,
    Integer,
    /// A unit enum variant (`optimised`, `North`, `Planner`).
    Variant,
    /// The name of a struct-like enum variant (`Box(` … `)`, `StraightLine(` … `)`).
    VariantName,
}

/// One leaf of the canonical text: its byte range, kind and field path.
#[derive(Debug, Clone)]
struct Site {
    range: std::ops::Range<usize>,
    leaf: Leaf,
    path: String,
}

#[derive(Debug)]
enum Frame {
    /// A struct (or struct variant): the current field, and a variant name to print before it.
    Struct { variant: Option<String>, key: Option<String> },
    /// A tuple, fixed array or list: the current element.
    Seq { variant: Option<String>, index: usize },
    /// `Some(…)`: invisible in paths.
    Some,
}

fn path_of(stack: &[Frame]) -> String {
    let mut path = String::new();
    for frame in stack {
        match frame {
            Frame::Struct { variant, key } => {
                if let Some(v) = variant {
                    path += &format!(".{v}");
                }
                if let Some(k) = key {
                    path += &format!(".{k}");
                }
            }
            Frame::Seq { variant, index } => {
                if let Some(v) = variant {
                    path += &format!(".{v}");
                }
                path += &format!("[{index}]");
            }
            Frame::Some => {}
        }
    }
    path.trim_start_matches('.').to_owned()
}

/// The leaves of compact RON as `ron::to_string` writes it (no spaces, no comments).
fn scan(text: &str) -> Vec<Site> {
    let bytes = text.as_bytes();
    let mut stack: Vec<Frame> = Vec::new();
    let mut sites = Vec::new();
    let mut i = 0;
    let mut pending_variant: Option<String> = None;
    while i < bytes.len() {
        let c = bytes[i];
        match c {
            b'"' => {
                i += 1;
                while bytes[i] != b'"' {
                    i += if bytes[i] == b'\\' { 2 } else { 1 };
                }
                i += 1;
            }
            b'(' | b'[' => {
                let variant = pending_variant.take();
                let is_struct = c == b'(' && {
                    let rest = &text[i + 1..];
                    let ident: String =
                        rest.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
                    !ident.is_empty() && rest[ident.len()..].starts_with(':')
                };
                stack.push(if variant.as_deref() == Some("Some") {
                    Frame::Some
                } else if is_struct {
                    Frame::Struct { variant, key: None }
                } else {
                    Frame::Seq { variant, index: 0 }
                });
                i += 1;
            }
            b')' | b']' => {
                stack.pop();
                i += 1;
            }
            b',' => {
                if let Some(Frame::Seq { index, .. }) = stack.last_mut() {
                    *index += 1;
                }
                i += 1;
            }
            b'-' | b'0'..=b'9' => {
                let start = i;
                i += 1;
                while i < bytes.len() && (bytes[i].is_ascii_alphanumeric() || b".+-".contains(&bytes[i])) {
                    i += 1;
                }
                let literal = &text[start..i];
                let leaf = if literal.contains(['.', 'e', 'i', 'N']) { Leaf::Float } else { Leaf::Integer };
                sites.push(Site { range: start..i, leaf, path: path_of(&stack) });
            }
            _ if c.is_ascii_alphabetic() || c == b'_' => {
                let start = i;
                while i < bytes.len() && (bytes[i].is_ascii_alphanumeric() || bytes[i] == b'_') {
                    i += 1;
                }
                let ident = &text[start..i];
                match bytes.get(i) {
                    Some(b':') => {
                        if let Some(Frame::Struct { key, .. }) = stack.last_mut() {
                            *key = Some(ident.to_owned());
                        }
                        i += 1;
                    }
                    Some(b'(') => {
                        if ident != "Some" {
                            sites.push(Site {
                                range: start..i,
                                leaf: Leaf::VariantName,
                                path: path_of(&stack),
                            });
                        }
                        pending_variant = Some(ident.to_owned());
                    }
                    _ => match ident {
                        "NaN" | "inf" => {
                            sites.push(Site { range: start..i, leaf: Leaf::Float, path: path_of(&stack) })
                        }
                        "None" | "true" | "false" => {}
                        _ => sites.push(Site { range: start..i, leaf: Leaf::Variant, path: path_of(&stack) }),
                    },
                }
            }
            _ => i += 1,
        }
    }
    sites
}

/// The replacements tried at a leaf.
fn mutations(leaf: Leaf) -> &'static [&'static str] {
    match leaf {
        Leaf::Float => &["-1", "0", "NaN", "inf", "-inf", "1e12"],
        // A float written into an integer field fails to parse at its own position anyway; an
        // integer beyond u32 is the absurd size.
        Leaf::Integer => &["-1", "0", "NaN", "inf", "-inf", "1000000000000"],
        Leaf::Variant | Leaf::VariantName => &["no_such_variant"],
    }
}

/// Whether a leaf is mutated: not when it lies in a middle element of a list
/// of more than three (`pan_deltas[5]`, `body_spheres[4].radius`), where the
/// first and last elements stand for the rest.
fn sampled(sites: &[Site], site: &Site) -> bool {
    site.path.match_indices('[').all(|(open, _)| {
        let list = &site.path[..open];
        let index = site.path[open + 1..].split(']').next().and_then(|i| i.parse::<usize>().ok());
        let siblings = list_indices(sites, list);
        siblings.len() <= 3
            || index.is_some_and(|i| siblings.first() == Some(&i) || siblings.last() == Some(&i))
    })
}

/// The element indices of the list at `list`, ascending.
fn list_indices(sites: &[Site], list: &str) -> Vec<usize> {
    let indices: BTreeSet<usize> = sites
        .iter()
        .filter_map(|s| s.path.strip_prefix(list)?.strip_prefix('[')?.split(']').next()?.parse().ok())
        .collect();
    indices.into_iter().collect()
}

/// The top-level section of a path: `gaze` of `gaze.pan_deltas[3]`, `obstacles` of `obstacles[0].yaw`.
fn section(path: &str) -> &str {
    path.split(['.', '[']).next().unwrap_or(path)
}

/// The text of each top-level field of the compact scene, by name.
fn sections(text: &str) -> std::collections::BTreeMap<&str, &str> {
    let bytes = text.as_bytes();
    let mut out = std::collections::BTreeMap::new();
    let (mut depth, mut in_string, mut start) = (0, false, 1);
    for (i, &c) in bytes.iter().enumerate() {
        match c {
            b'"' if i == 0 || bytes[i - 1] != b'\\' => in_string = !in_string,
            _ if in_string => {}
            b'(' | b'[' => depth += 1,
            b')' | b']' | b',' if depth == 1 => {
                let field = &text[start..i];
                if let Some((name, _)) = field.split_once(':') {
                    out.insert(name, field);
                }
                start = i + 1;
                if c != b',' {
                    depth -= 1;
                }
            }
            b')' | b']' => depth -= 1,
            _ => {}
        }
    }
    out
}

/// The sections whose mutations are checked in every scene: whether their
/// values are valid depends on the rest of the scene (a start inside the
/// workspace and clear of obstacles).
const SCENE_DEPENDENT: [&str; 4] = ["workspace", "robot", "room", "obstacles"];

/// Fields that a bad value elsewhere may legitimately be reported under: the
/// checks that relate two fields.
const CROSS_FIELD: [&str; 7] = [
    "robot.start",           // outside the workspace, or inside an obstacle (walls are the room's)
    "robot.goal",            // likewise
    "gaze.tau_c",            // must be at most max_age
    "room.max[",             // must exceed min
    "sensor.max_range",      // must exceed min_range
    "planner.horizon_speed", // the first horizon's length
    ".motion.waypoints[",    // times increase along the list
];

#[derive(Debug)]
struct Case {
    scene: String,
    path: String,
    value: &'static str,
    text: String,
}

#[derive(Debug, Default)]
struct Tally {
    valid_runs: usize,
    named: usize,
    cross_field: usize,
    failures: Vec<String>,
    /// The slowest cases, for the summary.
    slowest: Vec<(Duration, String)>,
}

fn check(case: &Case, dir: &Path, tally: &Mutex<Tally>) {
    let file = dir.join("bad.ron");
    std::fs::write(&file, &case.text).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_sim"))
        .args(["bad.ron", "--no-record", "--quiet"])
        .current_dir(dir)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("sim starts");
    let started = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break Some(status);
        }
        if started.elapsed() > TIMEOUT {
            // The child is ours: end it by its own handle.
            child.kill().unwrap();
            child.wait().unwrap();
            break None;
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut stderr).unwrap();
    let what = format!("{} with {} = {}", case.scene, case.path, case.value);
    let mut tally = tally.lock().unwrap();
    tally.slowest.push((started.elapsed(), what.clone()));
    tally.slowest.sort_by_key(|(took, _)| std::cmp::Reverse(*took));
    tally.slowest.truncate(5);
    let Some(status) = status else {
        tally.failures.push(format!("{what}: still running after {TIMEOUT:?}"));
        return;
    };
    let short = stderr.lines().count() <= 3 && !stderr.contains("panicked") && !stderr.contains("backtrace");
    match status.code() {
        Some(0) if short => tally.valid_runs += 1,
        Some(2) if short && stderr.starts_with("error: bad.ron") => {
            // The field itself, or the object it belongs to (`robot.start (…) is outside the workspace`).
            let parent = case.path.rfind(['.', '[']).map(|end| format!("{} ", &case.path[..end]));
            if stderr.contains(&case.path)
                || parent.is_some_and(|p| p.contains(['.', '[']) && stderr.contains(&p))
            {
                tally.named += 1;
            } else if CROSS_FIELD.iter().any(|f| stderr.contains(f)) {
                tally.cross_field += 1;
            } else {
                tally.failures.push(format!("{what}: the error does not name the field: {stderr}"));
            }
        }
        _ => tally.failures.push(format!("{what}: exit {status}: {stderr}")),
    }
}

#[test]
fn every_numeric_and_enum_field_of_every_shipped_scene_is_valid_or_rejected_by_name() {
    let scenes_dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../scenes");
    let mut paths: Vec<PathBuf> = std::fs::read_dir(&scenes_dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "ron"))
        .collect();
    paths.sort();
    assert!(paths.len() >= 5, "{paths:?}");

    let mut cases = Vec::new();
    let mut seen = BTreeSet::new();
    for path in &paths {
        let mut scene = Scene::load(path).unwrap().scene;
        scene.time_limit_s = 0.5;
        let text = ron::to_string(&scene).unwrap();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        let sites = scan(&text);
        assert!(sites.len() > 100, "{name}: only {} leaves found", sites.len());
        let sections = sections(&text);
        for site in sites.iter().filter(|site| sampled(&sites, site)) {
            let section = section(&site.path);
            for &value in mutations(site.leaf) {
                // A section shared unchanged with a scene already done gives the same verdict.
                let key =
                    (sections.get(section).copied().unwrap_or_default().to_owned(), site.path.clone(), value);
                if !SCENE_DEPENDENT.contains(&section) && !seen.insert(key) {
                    continue;
                }
                let mut mutated = text.clone();
                mutated.replace_range(site.range.clone(), value);
                cases.push(Case { scene: name.clone(), path: site.path.clone(), value, text: mutated });
            }
        }
    }

    let started = Instant::now();
    let tally = Mutex::new(Tally::default());
    let next = AtomicUsize::new(0);
    let workers = std::thread::available_parallelism().map_or(2, |n| n.get()).clamp(2, 4);
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| {
                let dir = tempfile::tempdir().unwrap();
                while let Some(case) = cases.get(next.fetch_add(1, Ordering::Relaxed)) {
                    check(case, dir.path(), &tally);
                }
            });
        }
    });
    let tally = tally.into_inner().unwrap();
    eprintln!(
        "{} mutations in {:.1} s: {} valid runs, {} rejected naming the field, {} rejected by a check relating two \
         fields; slowest: {:?}",
        cases.len(),
        started.elapsed().as_secs_f64(),
        tally.valid_runs,
        tally.named,
        tally.cross_field,
        tally.slowest
    );
    assert!(tally.failures.is_empty(), "{} failures:\n{}", tally.failures.len(), tally.failures.join("\n"));
    assert!(tally.valid_runs > 0 && tally.named > tally.cross_field, "{tally:?}");
}

#[test]
fn the_scanner_finds_paths_as_errors_name_them() {
    let text = "(name:\"a,b(\",gaze:(method:optimised,pan_deltas:[-1.0,2.0]),obstacles:[(shape:Box(half_extents:(0.1,0.2,0.3)),motion:Some((waypoints:[(t:1.0)])))],driver:StraightLine(speed:0.15),seed:3,x:NaN)";
    let sites: Vec<(String, Leaf)> = scan(text).into_iter().map(|s| (s.path, s.leaf)).collect();
    let expected = [
        ("gaze.method", Leaf::Variant),
        ("gaze.pan_deltas[0]", Leaf::Float),
        ("gaze.pan_deltas[1]", Leaf::Float),
        ("obstacles[0].shape", Leaf::VariantName),
        ("obstacles[0].shape.Box.half_extents[0]", Leaf::Float),
        ("obstacles[0].shape.Box.half_extents[1]", Leaf::Float),
        ("obstacles[0].shape.Box.half_extents[2]", Leaf::Float),
        ("obstacles[0].motion.waypoints[0].t", Leaf::Float),
        ("driver", Leaf::VariantName),
        ("driver.StraightLine.speed", Leaf::Float),
        ("seed", Leaf::Integer),
        ("x", Leaf::Float),
    ];
    let expected: Vec<(String, Leaf)> = expected.iter().map(|(p, l)| (p.to_string(), *l)).collect();
    assert_eq!(sites, expected);
    let sections = sections(text);
    assert_eq!(sections["name"], "name:\"a,b(\"");
    assert_eq!(sections["gaze"], "gaze:(method:optimised,pan_deltas:[-1.0,2.0])");
    assert_eq!(sections["x"], "x:NaN");
    assert_eq!(sections.len(), 6);
}
