//! Every citation of the project's specification points at something that
//! exists: a reader can go from any formula or semantic in the code to its
//! section of `docs/SPEC.md`.
//!
//! The test walks the repository (the parent of this crate's directory;
//! `target*`, `.git`, virtual environments, `node_modules` and
//! `__pycache__` skipped) over `.rs`, `.md`, `.py`, `.toml`, `.yaml` and
//! `.yml` files, and checks:
//!
//! 1. **Section citations.** A citation is the word `SPEC` followed by
//!    ` §` or `.md §` (so `docs/SPEC.md §7` counts too) and a section number
//!    `N` or `N.M…`, optionally continued by further numbers: a range or
//!    alternative (`–`, `-` or `/`, then an optional `§`) or a list
//!    (`, §`, ` and §`, ` or §`). Every number, both ends of a range, must
//!    be the number of a heading of `docs/SPEC.md` (a line `#… N. Title`,
//!    `#… N.M Title` or `#… §N.M Title`). A section sign after `SPEC`
//!    with no number after it is an error too.
//! 2. **Paper equations.** A paper-equation citation is the letter `P`
//!    followed by 1–2 ASCII digits, not part of a longer word (no letter,
//!    digit or `_` on either side), with a value of at least 1. `P0` and
//!    `P₀` are the initial covariance, not an equation, and are never
//!    citations. A range `P<a>–P<b>` (also with `-`, and with the
//!    parenthesised form `(P<a>)–(P<b>)`) cites every equation from a to b.
//!    Every cited equation must carry its label — `(P<n>)` — somewhere in
//!    `docs/SPEC.md`, and outside `docs/SPEC.md` the same line or the line
//!    before must hold a section citation, so the reader knows where to
//!    look.
//! 3. **Nothing points into the shared directory** beside the repository:
//!    no relative path into it, no absolute path, no name of its SPEC file.
//!
//! Every problem is reported with its file and line, all at once.

use std::collections::BTreeSet;
use std::fs;
use std::path::{Path, PathBuf};

/// The section sign.
const SECTION: char = '\u{a7}';

/// File extensions that are searched.
const EXTENSIONS: [&str; 6] = ["rs", "md", "py", "toml", "yaml", "yml"];

/// The repository root: the parent of this crate's directory.
fn repository() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Whether a directory is build output, version control or an environment.
fn skipped(dir: &Path) -> bool {
    let name = dir.file_name().and_then(|n| n.to_str()).unwrap_or("");
    name.starts_with("target")
        || name == ".git"
        || name == "node_modules"
        || name == "__pycache__"
        || name.starts_with(".venv")
        || name.starts_with("venv")
        || name == ".tox"
        || dir.join("pyvenv.cfg").exists()
}

/// Every searched file under `dir`, in a stable order.
fn files(dir: &Path, found: &mut Vec<PathBuf>) {
    let Ok(entries) = fs::read_dir(dir) else {
        return;
    };
    let mut paths: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
    paths.sort();
    for path in paths {
        if path.is_dir() {
            if !skipped(&path) {
                files(&path, found);
            }
        } else if path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| EXTENSIONS.contains(&e))
        {
            found.push(path);
        }
    }
}

/// A section number at the start of `text` (`4`, `4.3`, `1.10.2`), and the
/// rest. A trailing dot is punctuation, not part of the number.
fn section_number(text: &str) -> Option<(String, &str)> {
    let bytes = text.as_bytes();
    let digits_from = |start: usize| start + bytes[start..].iter().take_while(|b| b.is_ascii_digit()).count();
    let mut end = digits_from(0);
    if end == 0 {
        return None;
    }
    while end + 1 < bytes.len() && bytes[end] == b'.' && bytes[end + 1].is_ascii_digit() {
        end = digits_from(end + 1);
    }
    Some((text[..end].to_string(), &text[end..]))
}

/// The section numbers headed in `spec`.
fn headed_sections(spec: &str) -> BTreeSet<String> {
    let mut sections = BTreeSet::new();
    for line in spec.lines() {
        let Some(heading) = line.strip_prefix('#') else {
            continue;
        };
        let heading = heading.trim_start_matches('#').trim_start();
        let heading = heading.strip_prefix(SECTION).unwrap_or(heading).trim_start();
        if let Some((number, rest)) = section_number(heading) {
            if rest.is_empty() || rest.starts_with(' ') || rest.starts_with('.') {
                sections.insert(number);
            }
        }
    }
    sections
}

/// The section numbers one citation names, after its first `§`: `Err` when
/// no number follows.
fn cited_sections(after_mark: &str) -> Result<Vec<String>, ()> {
    let (first, mut rest) = section_number(after_mark).ok_or(())?;
    let mut numbers = vec![first];
    loop {
        let continuation = ["–", "-", "/"]
            .iter()
            .find_map(|sep| rest.strip_prefix(sep))
            .map(|r| r.strip_prefix(SECTION).unwrap_or(r))
            .or_else(|| {
                [", ", " and ", " or "]
                    .iter()
                    .find_map(|sep| rest.strip_prefix(sep))
                    .and_then(|r| r.strip_prefix(SECTION))
            });
        match continuation.and_then(section_number) {
            Some((number, tail)) => {
                numbers.push(number);
                rest = tail;
            }
            None => return Ok(numbers),
        }
    }
}

/// Every section citation of `line`: `(column, Ok(numbers))` or
/// `(column, Err(()))` for a mark with no number.
fn section_citations(line: &str) -> Vec<(usize, Result<Vec<String>, ()>)> {
    let mut found = Vec::new();
    for (at, _) in line.match_indices("SPEC") {
        let before = line[..at].chars().next_back();
        if before.is_some_and(|c| c.is_alphanumeric() || c == '_') {
            continue;
        }
        let after = &line[at + "SPEC".len()..];
        let mark = after.strip_prefix(".md").unwrap_or(after);
        let Some(mark) = mark.strip_prefix(' ').and_then(|m| m.strip_prefix(SECTION)) else {
            continue;
        };
        found.push((at, cited_sections(mark)));
    }
    found
}

fn is_word(c: char) -> bool {
    c.is_alphanumeric() || c == '_'
}

/// The paper equations `line` cites (see the module documentation).
fn equation_citations(line: &str) -> Vec<u32> {
    let chars: Vec<char> = line.chars().collect();
    // A standalone `P<n>` token starting at `i`: its value and end index.
    let token = |i: usize| -> Option<(u32, usize)> {
        if chars.get(i) != Some(&'P') || (i > 0 && is_word(chars[i - 1])) {
            return None;
        }
        let mut end = i + 1;
        while end < chars.len() && chars[end].is_ascii_digit() && end - i <= 2 {
            end += 1;
        }
        let digits: String = chars[i + 1..end].iter().collect();
        if digits.is_empty() || chars.get(end).is_some_and(|&c| is_word(c)) {
            return None;
        }
        let value: u32 = digits.parse().ok()?;
        (value >= 1).then_some((value, end))
    };
    let mut cited = Vec::new();
    let mut i = 0;
    while i < chars.len() {
        let Some((first, end)) = token(i) else {
            i += 1;
            continue;
        };
        // A range: `P<a>–P<b>`, `(P<a>)–(P<b>)`, with `–` or `-`.
        let mut j = end;
        if chars.get(j) == Some(&')') {
            j += 1;
        }
        let range_end = if matches!(chars.get(j), Some('–') | Some('-')) {
            let mut k = j + 1;
            if chars.get(k) == Some(&'(') {
                k += 1;
            }
            token(k)
        } else {
            None
        };
        match range_end {
            Some((last, after)) if last >= first => {
                cited.extend(first..=last);
                i = after;
            }
            _ => {
                cited.push(first);
                i = end;
            }
        }
    }
    cited
}

/// The equation labels `(P<n>)` of `spec`.
fn equation_labels(spec: &str) -> BTreeSet<u32> {
    let mut labels = BTreeSet::new();
    for (at, _) in spec.match_indices("(P") {
        let digits: String = spec[at + 2..].chars().take_while(char::is_ascii_digit).collect();
        if spec[at + 2 + digits.len()..].starts_with(')') {
            if let Ok(n) = digits.parse() {
                labels.insert(n);
            }
        }
    }
    labels
}

/// Paths that would point into the shared directory beside the repository,
/// built at run time so that this file does not contain them.
fn forbidden_paths() -> [String; 3] {
    let shared = "shared";
    [
        format!("../{shared}"),
        format!("/work/{shared}"),
        format!("{shared}/{}", "SPEC.md"),
    ]
}

/// All problems found in the repository at `root`, one line each.
fn problems(root: &Path) -> Vec<String> {
    let spec_path = root.join("docs").join("SPEC.md");
    let Ok(spec) = fs::read_to_string(&spec_path) else {
        return vec![format!("{} is missing", spec_path.display())];
    };
    let sections = headed_sections(&spec);
    let labels = equation_labels(&spec);
    let forbidden = forbidden_paths();
    let mut all = Vec::new();
    files(root, &mut all);
    let mut problems = Vec::new();
    for path in &all {
        let Ok(bytes) = fs::read(path) else {
            continue;
        };
        let text = String::from_utf8_lossy(&bytes);
        let shown = path.strip_prefix(root).unwrap_or(path).display().to_string();
        let is_spec = path.ends_with(Path::new("docs").join("SPEC.md"));
        let mut previous_cites_spec = false;
        for (index, line) in text.lines().enumerate() {
            let place = format!("{shown}:{}", index + 1);
            let citations = section_citations(line);
            for (column, numbers) in &citations {
                match numbers {
                    Err(()) => problems.push(format!(
                        "{place}: `{}` has no section number",
                        &line[*column..].chars().take(12).collect::<String>()
                    )),
                    Ok(numbers) => {
                        for number in numbers.iter().filter(|n| !sections.contains(*n)) {
                            problems.push(format!(
                                "{place}: cites SPEC {SECTION}{number}, but docs/SPEC.md has no heading {number}"
                            ));
                        }
                    }
                }
            }
            let cites_spec = !citations.is_empty();
            let equations = equation_citations(line);
            for n in equations.iter().filter(|n| !labels.contains(*n)) {
                problems.push(format!(
                    "{place}: cites paper equation P{n}, but docs/SPEC.md has no label (P{n})"
                ));
            }
            if !is_spec && !equations.is_empty() && !cites_spec && !previous_cites_spec {
                problems.push(format!(
                    "{place}: cites paper equation P{} without its SPEC section on this line or the one before \
                     (write e.g. `SPEC {SECTION}4.3 (P{})`)",
                    equations[0], equations[0]
                ));
            }
            for needle in &forbidden {
                if line.contains(needle.as_str()) {
                    problems.push(format!(
                        "{place}: points into the shared directory (`{needle}`); cite docs/SPEC.md instead"
                    ));
                }
            }
            previous_cites_spec = cites_spec;
        }
    }
    problems
}

#[test]
fn every_spec_citation_names_a_section_and_label_of_docs_spec() {
    let root = repository();
    let problems = problems(&root);
    assert!(
        problems.is_empty(),
        "{} broken citation(s) of docs/SPEC.md:\n{}",
        problems.len(),
        problems.join("\n")
    );
}

#[test]
fn the_parsers_read_the_citation_forms_in_use() {
    // `P` and the section sign are spliced in, so that this file holds no
    // citation of its own.
    const P: char = 'P';
    let s = SECTION;
    let spec = format!(
        "# x\n## 4. Filters\n### 4.3 IMCC update\n### {s}6.1 Metrics\nJ(x)   ({P}22)\n({P}9) and ({P}10)"
    );
    let sections = headed_sections(&spec);
    assert_eq!(
        sections,
        ["4", "4.3", "6.1"].map(String::from).into_iter().collect()
    );
    assert_eq!(equation_labels(&spec), [9, 10, 22].into_iter().collect());

    let cite = |line: &str| -> Vec<Result<Vec<String>, ()>> {
        section_citations(line).into_iter().map(|(_, n)| n).collect()
    };
    let numbers = |list: &[&str]| Ok(list.iter().map(|n| n.to_string()).collect::<Vec<_>>());
    assert_eq!(
        cite(&format!("(SPEC {s}4.1, {s}4.3, {s}4.4)")),
        vec![numbers(&["4.1", "4.3", "4.4"])]
    );
    assert_eq!(
        cite(&format!("SPEC {s}4.1–4.4: CKF")),
        vec![numbers(&["4.1", "4.4"])]
    );
    assert_eq!(
        cite(&format!("SPEC {s}3 and {s}4.6.")),
        vec![numbers(&["3", "4.6"])]
    );
    assert_eq!(
        cite(&format!("SPEC {s}4.3 step 3, 5 lanes")),
        vec![numbers(&["4.3"])]
    );
    assert_eq!(cite(&format!("docs/SPEC.md {s}7): CSV")), vec![numbers(&["7"])]);
    assert_eq!(
        cite(&format!("SPEC {s}1-2 and SPEC {s}4.1/4.2")),
        vec![numbers(&["1", "2"]), numbers(&["4.1", "4.2"])]
    );
    assert_eq!(cite(&format!("the SPEC {s}N form")), vec![Err(())]);
    assert!(cite(&format!("SPECTRE {s}4, SPEC column, ASPEC {s}2")).is_empty());

    assert_eq!(
        equation_citations(&format!("({P}1)–({P}3) and {P}13, {P}17")),
        vec![1, 2, 3, 13, 17]
    );
    assert_eq!(
        equation_citations(&format!("paper {P}34–{P}37: ({P}38).")),
        vec![34, 35, 36, 37, 38]
    );
    let not_equations = format!("reset to {P}0, {P}₀ diagonal, {P}⁻, {P}_zz, X{P}1, {P}100, p11");
    assert!(equation_citations(&not_equations).is_empty());
}

#[test]
fn a_broken_citation_is_reported() {
    const P: char = 'P';
    let s = SECTION;
    let root = std::env::temp_dir().join(format!("sideslip-spec-citations-{}", std::process::id()));
    let docs = root.join("docs");
    fs::create_dir_all(&docs).expect("temporary directory");
    fs::write(
        docs.join("SPEC.md"),
        format!("## 1. Model\n### 1.2 Dynamics\nf  ({P}1)\n"),
    )
    .expect("write");
    let good = format!("// SPEC {s}1.2 ({P}1)\n");
    fs::write(root.join("good.rs"), &good).expect("write");
    assert_eq!(problems(&root), Vec::<String>::new());
    let broken = format!(
        "{good}// SPEC {s}1.3\n//\n// ({P}2)\n// see ../{}/notes\n",
        "shared"
    );
    fs::write(root.join("broken.rs"), broken).expect("write");
    let found = problems(&root);
    fs::remove_dir_all(&root).ok();
    assert_eq!(found.len(), 4, "{found:#?}");
    assert!(found[0].contains("broken.rs:2") && found[0].contains("no heading 1.3"));
    assert!(found[1].contains("broken.rs:4") && found[1].contains(&format!("no label ({P}2)")));
    assert!(found[2].contains("broken.rs:4") && found[2].contains("without its SPEC section"));
    assert!(found[3].contains("broken.rs:5") && found[3].contains("shared directory"));
}
