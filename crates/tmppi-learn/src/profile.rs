//! Experiment profiles: the study's `quick` and `paper` settings as data.
//!
//! The built-in profiles are the TOML files in `experiments/`, compiled in; a user's own
//! TOML file in the same shape works too. Each job's settings live next to the job
//! ([`CollectSettings`] in `collect`, [`TrainSettings`] in `train`, [`EvalSettings`] in
//! `eval`); the profile only composes them, so no job depends on the profile.

use std::path::Path;

use serde::{Deserialize, Serialize};

use tmppi_envs::registry::TaskKind;

use crate::LearnError;
pub use crate::collect::CollectSettings;
use crate::eval::EvalSettings;
use crate::train::TrainSettings;

/// A profile's settings for one task: `collect`, `train` and `eval` are required;
/// `teacher` adds the strong teacher's dataset and model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct TaskProfile {
    /// Data collection (the study's: the labels are the collecting MPPI's plans).
    pub collect: CollectSettings,
    /// The study's model and its training.
    pub train: TrainSettings,
    /// The evaluation.
    pub eval: EvalSettings,
    /// The teacher's dataset (its `collect.teacher` is required) and model.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub teacher: Option<TeacherProfile>,
}

/// The learned warm start trained on a strong offline teacher's plans.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TeacherProfile {
    /// Its data collection, with the teacher.
    pub collect: CollectSettings,
    /// Its model and training.
    pub train: TrainSettings,
    /// DAgger rounds after the first model (absent: none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dagger: Option<DaggerSettings>,
}

/// DAgger: rounds in which the learned controller (its plan a candidate) drives on new
/// maps, the teacher labels the states it visits, and the model is trained again on
/// everything so far.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DaggerSettings {
    /// Rounds (at least 1).
    pub rounds: usize,
    /// K the learned controller plans with while driving.
    pub samples: usize,
}

impl TaskProfile {
    /// The collection settings: the teacher's with `teacher`, else the study's.
    pub fn collect_settings(&self, teacher: bool) -> Result<&CollectSettings, LearnError> {
        match (teacher, &self.teacher) {
            (false, _) => Ok(&self.collect),
            (true, Some(t)) => Ok(&t.collect),
            (true, None) => Err(no_teacher()),
        }
    }

    /// The DAgger settings of the teacher's section.
    pub fn dagger_settings(&self) -> Result<&DaggerSettings, LearnError> {
        self.teacher
            .as_ref()
            .and_then(|t| t.dagger.as_ref())
            .ok_or_else(|| LearnError::InvalidConfig {
                field: "teacher.dagger".into(),
                reason: "the profile has no `[TASK.teacher.dagger]` section (rounds, samples)"
                    .into(),
            })
    }

    /// The training settings for a dataset collected with or without a teacher.
    pub fn train_settings(&self, teacher: bool) -> Result<&TrainSettings, LearnError> {
        match (teacher, &self.teacher) {
            (false, _) => Ok(&self.train),
            (true, Some(t)) => Ok(&t.train),
            (true, None) => Err(no_teacher()),
        }
    }
}

fn no_teacher() -> LearnError {
    LearnError::InvalidConfig {
        field: "teacher".into(),
        reason: "the profile has no `[TASK.teacher.collect]` / `[TASK.teacher.train]` section"
            .into(),
    }
}

/// An experiment profile: settings per task, each under the task's registry name
/// (`[nav2d.collect]`, …). A task a profile leaves out cannot be run with it (nothing
/// falls back to another task's or built-in values); a name that is not a registered
/// task is an error. It is read straight from the TOML document (no buffering), so an
/// error points at its line and column.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Profile {
    /// The profile's name (a file's stem when the file gives none).
    pub name: String,
    /// The settings of each task it defines, by task name.
    #[serde(flatten)]
    pub tasks: std::collections::BTreeMap<String, TaskProfile>,
}

impl<'de> Deserialize<'de> for Profile {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct Sections;
        impl<'de> serde::de::Visitor<'de> for Sections {
            type Value = Profile;

            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a profile: an optional `name` and a section per task")
            }

            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                mut map: A,
            ) -> Result<Profile, A::Error> {
                use serde::de::Error;
                let mut profile = Profile {
                    name: String::new(),
                    tasks: Default::default(),
                };
                while let Some(key) = map.next_key::<String>()? {
                    if key == "name" {
                        profile.name = map.next_value()?;
                        continue;
                    }
                    key.parse::<TaskKind>().map_err(A::Error::custom)?;
                    let task: TaskProfile = map.next_value()?;
                    if profile.tasks.insert(key.clone(), task).is_some() {
                        return Err(A::Error::custom(format!("`{key}` is defined twice")));
                    }
                }
                Ok(profile)
            }
        }
        deserializer.deserialize_map(Sections)
    }
}

/// The most bytes a profile file may hold.
pub const MAX_PROFILE_BYTES: u64 = 1 << 20;

/// The line (1-based) of `key` in the section `[section]` of a TOML text, if it is
/// written there as `key = …`.
fn line_of(text: &str, section: &str, key: &str) -> Option<usize> {
    let header = format!("[{section}]");
    let mut inside = false;
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.starts_with('[') {
            inside = line == header;
        } else if inside
            && line
                .strip_prefix(key)
                .is_some_and(|rest| rest.trim_start().starts_with('='))
        {
            return Some(i + 1);
        }
    }
    None
}

/// A setting's error in the section `prefix` of a profile: the field named in full
/// (`nav2d.collect.maps`), with the file and, where it is written, the line.
fn in_profile(source: &str, text: &str, prefix: &str, e: LearnError) -> LearnError {
    let LearnError::InvalidConfig { field, reason } = e else {
        return e;
    };
    let field = format!("{prefix}{field}");
    let (section, key) = field.rsplit_once('.').unwrap_or(("", &field));
    let at = line_of(text, section, key).map_or(String::new(), |l| format!(", line {l}"));
    LearnError::Parse {
        source_name: source.into(),
        message: format!("section `[{section}]`{at}: invalid `{key}`: {reason}"),
    }
}

/// Checks that `name` is a plain name, as a profile's must be: the default output
/// folders are named after it (`runs/data-TASK-NAME`, …), so it holds only letters,
/// digits, `-`, `_` and `.`, and is not `.` or `..` (never a path); says what is wrong.
pub fn check_plain_name(name: &str) -> Result<(), String> {
    let rule = "a profile's name names its output folders (runs/data-TASK-NAME, …), so it \
                may hold only letters, digits, `-`, `_` and `.`, and is not `.` or `..`";
    if name.is_empty() {
        return Err(format!("is empty; {rule}"));
    }
    if name == "." || name == ".." {
        return Err(format!("`{name}` is not a plain name; {rule}"));
    }
    if let Some(c) = name
        .chars()
        .find(|c| !(c.is_alphanumeric() || matches!(c, '-' | '_' | '.')))
    {
        return Err(format!(
            "`{name}` is not a plain name (it holds {c:?}); {rule}"
        ));
    }
    Ok(())
}

/// The line (1-based) of the top-level `key = …` of a TOML text (before any section).
fn top_level_line(text: &str, key: &str) -> Option<usize> {
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.starts_with('[') {
            return None;
        }
        if line
            .strip_prefix(key)
            .is_some_and(|rest| rest.trim_start().starts_with('='))
        {
            return Some(i + 1);
        }
    }
    None
}

/// The built-in profiles, by name.
const BUILT_IN: [(&str, &str); 2] = [
    ("quick", include_str!("../../../experiments/quick.toml")),
    ("paper", include_str!("../../../experiments/paper.toml")),
];

impl Profile {
    /// A built-in profile (`quick`, `paper`) or a TOML file.
    pub fn resolve(name_or_path: &str) -> Result<Self, LearnError> {
        if let Some((name, text)) = BUILT_IN.iter().find(|(n, _)| *n == name_or_path) {
            return Self::parse(text, &format!("the built-in profile `{name}`"));
        }
        let path = Path::new(name_or_path);
        if !path.exists() {
            return Err(LearnError::InvalidConfig {
                field: "profile".into(),
                reason: format!(
                    "`{name_or_path}` is neither a built-in profile ({}) nor a file",
                    BUILT_IN.map(|b| b.0).join(", ")
                ),
            });
        }
        let text = crate::files::read_text_capped(path, MAX_PROFILE_BYTES)?;
        let mut profile = Self::parse(&text, &path.display().to_string())?;
        if profile.name.is_empty() {
            // The output folders are named after the profile.
            profile.name = path
                .file_stem()
                .map_or("profile".into(), |s| s.to_string_lossy().into_owned());
            check_plain_name(&profile.name).map_err(|reason| LearnError::Parse {
                source_name: path.display().to_string(),
                message: format!(
                    "gives no `name`, and its file's name {reason}: add a top-level \
                     `name = \"…\"` of letters, digits, `-`, `_` and `.`"
                ),
            })?;
        }
        Ok(profile)
    }

    /// Parses and validates a profile; `source` names it in errors.
    pub fn parse(text: &str, source: &str) -> Result<Self, LearnError> {
        let profile: Profile = toml::from_str(text).map_err(|e| LearnError::Parse {
            source_name: source.into(),
            message: e.to_string(),
        })?;
        // A name given is a plain name (absent, a file's stem stands in for it).
        if !profile.name.is_empty() {
            check_plain_name(&profile.name).map_err(|reason| LearnError::Parse {
                source_name: source.into(),
                message: format!(
                    "{}invalid `name`: {reason}",
                    top_level_line(text, "name").map_or(String::new(), |l| format!("line {l}: "))
                ),
            })?;
        }
        profile.check(text, source)?;
        Ok(profile)
    }

    /// Checks every setting of the profile, as [`Profile::parse`] does: an error names
    /// `source`, the section and the field, and the line where `text` (the profile's
    /// TOML, empty for a profile made in code) writes it.
    pub fn check(&self, text: &str, source: &str) -> Result<(), LearnError> {
        let profile = self;
        if profile.tasks.is_empty() {
            return Err(LearnError::Parse {
                source_name: source.into(),
                message: "defines no task: it needs a `[TASK.collect]`, `[TASK.train]` and \
                          `[TASK.eval]` section for a task such as nav2d"
                    .into(),
            });
        }
        for (name, task) in &profile.tasks {
            let section = |prefix: &str, result: Result<(), LearnError>| {
                result.map_err(|e| in_profile(source, text, &format!("{name}.{prefix}"), e))
            };
            let invalid = |field: &str, reason: String| {
                let e = LearnError::InvalidConfig {
                    field: field.into(),
                    reason,
                };
                in_profile(source, text, &format!("{name}."), e)
            };
            section("", task.collect.validate())?;
            section("", task.train.validate())?;
            section("", task.eval.validate())?;
            if task.collect.teacher.is_some() {
                return Err(invalid(
                    "collect.teacher",
                    "the study's collection has no teacher; the teacher's dataset is \
                             `[TASK.teacher.collect]` with `[TASK.teacher.collect.teacher]`"
                        .into(),
                ));
            }
            if let Some(t) = &task.teacher {
                section("teacher.", t.collect.validate())?;
                section("teacher.", t.train.validate())?;
                if let Some(d) = &t.dagger {
                    let maps = (d.rounds + 1).saturating_mul(t.collect.maps);
                    if d.rounds == 0 || d.samples == 0 || maps > crate::dataset::MAX_TRAINING_MAPS {
                        return Err(invalid(
                            "teacher.dagger",
                            format!(
                                "rounds and samples must be at least 1, and the rounds' maps \
                                 ((rounds + 1) × maps = {maps}) at most {}",
                                crate::dataset::MAX_TRAINING_MAPS
                            ),
                        ));
                    }
                }
                if t.collect.teacher.is_none() {
                    return Err(invalid(
                        "teacher.collect.teacher",
                        "is required: the teacher's samples, iterations, temperature \
                                 and repeat_every"
                            .into(),
                    ));
                }
            }
        }
        Ok(())
    }

    /// The settings of task `task`; an unknown task, or one the profile leaves out, is
    /// an error. (A profile read from a file holds registered tasks only; one built in
    /// code may hold a task of the caller's own.)
    pub fn task(&self, task: &str) -> Result<&TaskProfile, LearnError> {
        if let Some(settings) = self.tasks.get(task) {
            return Ok(settings);
        }
        task.parse::<TaskKind>()?;
        Err(LearnError::InvalidConfig {
            field: format!("profile `{}`", self.name),
            reason: format!(
                "defines no `[{task}.collect]`, `[{task}.train]`, `[{task}.eval]` settings"
            ),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::features::FeatureLayout;

    #[test]
    fn built_in_profiles_have_the_studys_values() {
        let quick = Profile::resolve("quick").unwrap();
        let paper = Profile::resolve("paper").unwrap();
        let [quick_nav, quick_racing, paper_nav, paper_racing] = [
            (&quick, "nav2d"),
            (&quick, "racing"),
            (&paper, "nav2d"),
            (&paper, "racing"),
        ]
        .map(|(p, t)| p.task(t).unwrap().clone());
        assert_eq!(quick_nav.collect.maps, 40);
        assert_eq!(quick_nav.collect.samples, 300);
        assert_eq!(quick_racing.collect.maps, 30);
        assert_eq!(quick_racing.collect.samples, 2500);
        assert_eq!(paper_nav.collect.maps, 1000);
        assert_eq!(paper_nav.collect.samples, 1000);
        assert_eq!(paper_racing.collect.maps, 300);
        assert_eq!(paper_racing.collect.samples, 10_000);
        let (q, p) = (&quick_nav.train, &paper_nav.train);
        assert_eq!(
            (q.d_model, q.encoder_layers, q.decoder_layers, q.batch_size),
            (128, 2, 2, 128)
        );
        assert_eq!((q.epochs, q.patience), (80, 15));
        assert_eq!(quick_racing.train.batch_size, 64);
        assert_eq!(
            (p.d_model, p.heads, p.encoder_layers, p.decoder_layers),
            (256, 8, 3, 3)
        );
        assert_eq!(
            (p.feed_forward, p.batch_size, p.epochs, p.patience),
            (512, 256, 2000, 50)
        );
        assert_eq!((p.dropout, p.learning_rate), (0.1, 5e-4));
        assert_eq!(quick_nav.eval.samples, vec![50, 100, 200, 300, 400, 500]);
        assert_eq!(quick_nav.eval.moving_obstacles, vec![0, 3, 6, 9, 12, 15]);
        assert_eq!(
            paper_racing.eval.samples,
            vec![5000, 6000, 7000, 8000, 9000, 10000]
        );
        assert_eq!(
            paper_racing.eval.moving_obstacles,
            vec![0, 10, 20, 30, 40, 50]
        );
        assert_eq!(paper_racing.eval.episodes, 10);
        // The study's variant keeps the study's loss; the teacher's is L1 on robot-frame
        // features, its teacher ≥ 10× the smallest evaluated K (navigation) and at least
        // the largest (racing); the quick navigation evaluation has ≥ 50 maps.
        assert!(quick_nav.eval.episodes >= 50);
        for (task, largest) in [
            (&quick_nav, false),
            (&quick_racing, true),
            (&paper_nav, false),
            (&paper_racing, true),
        ] {
            assert_eq!(task.train.huber_delta, 1.0);
            let t = task.teacher.as_ref().expect("a teacher section");
            let teacher = t.collect.teacher.as_ref().unwrap();
            let k = &task.eval.samples;
            let bar = match largest {
                true => *k.iter().max().unwrap(),
                false => 10 * k.iter().min().unwrap(),
            };
            assert!(teacher.samples >= bar && teacher.iterations >= 2);
            assert_eq!(t.train.huber_delta, 0.0);
            assert_eq!(t.collect.features, FeatureLayout::RobotFrame);
        }
    }

    #[test]
    fn model_sizes_are_checked_when_the_profile_is_read() {
        let quick = include_str!("../../../experiments/quick.toml");
        let no_heads = quick.replacen("heads = 8", "heads = 0", 1);
        let err = Profile::parse(&no_heads, "mine.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("mine.toml: section `[nav2d.train]`, line 11: invalid `heads`"),
            "{err}"
        );
        // 8 heads do not divide d_model = 100.
        let indivisible = quick.replacen("d_model = 128", "d_model = 100", 1);
        let err = Profile::parse(&indivisible, "mine.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("section `[nav2d.train]`, line 11: invalid `heads`")
                && err.contains("8 heads do not divide d_model = 100"),
            "{err}"
        );
        // The teacher's section too.
        let teacher = quick.find("[nav2d.teacher.train]").unwrap();
        let bad = format!(
            "{}{}",
            &quick[..teacher],
            quick[teacher..].replacen("heads = 4", "heads = 0", 1)
        );
        let err = Profile::parse(&bad, "mine.toml").unwrap_err().to_string();
        assert!(
            err.contains("mine.toml: section `[nav2d.teacher.train]`, line 48: invalid `heads`"),
            "{err}"
        );
    }

    #[test]
    fn bad_profiles_are_named() {
        let err = Profile::resolve("quik").unwrap_err();
        assert!(err.to_string().contains("quik"), "{err}");
        // A value out of range names its field.
        let quick = include_str!("../../../experiments/quick.toml");
        let zero = quick.replacen("maps = 40", "maps = 0", 1);
        let err = Profile::parse(&zero, "mine.toml").unwrap_err().to_string();
        assert!(
            err.contains("mine.toml: section `[nav2d.collect]`, line 5: invalid `maps`"),
            "{err}"
        );
        // A partial section, an empty profile and a missing task are errors, never
        // another task's or built-in values.
        let partial = quick.replacen("samples = 300\n", "", 1);
        let err = Profile::parse(&partial, "mine.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("mine.toml") && err.contains("samples"),
            "{err}"
        );
        let err = Profile::parse("name = \"empty\"\n", "mine.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("defines no task"), "{err}");
        let nav_only = &quick[..quick.find("[racing.collect]").unwrap()];
        let profile = Profile::parse(nav_only, "mine.toml").unwrap();
        profile.task("nav2d").unwrap();
        let err = profile.task("racing").unwrap_err().to_string();
        assert!(err.contains("defines no `[racing.collect]`"), "{err}");
        let err = profile.task("boat").unwrap_err().to_string();
        assert!(err.contains("`boat` is not a task"), "{err}");
        let boat = nav_only.replace("[nav2d.", "[boat.");
        let err = Profile::parse(&boat, "mine.toml").unwrap_err().to_string();
        assert!(
            err.contains("mine.toml") && err.contains("`boat` is not a task"),
            "{err}"
        );
        let err = Profile::parse("[nav2d.collect]\nmapz = 3\n", "mine.toml").unwrap_err();
        assert!(
            err.to_string().contains("mine.toml") && err.to_string().contains("mapz"),
            "{err}"
        );
    }

    /// The line and column toml reports, as `line L, column C`.
    fn position(err: &str) -> Option<(usize, usize)> {
        let at = err.split("line ").nth(1)?;
        let (line, rest) = at.split_once(", column ")?;
        let column: String = rest.chars().take_while(char::is_ascii_digit).collect();
        Some((line.trim().parse().ok()?, column.parse().ok()?))
    }

    #[test]
    fn profile_errors_point_at_the_file_section_and_line() {
        let quick = include_str!("../../../experiments/quick.toml");
        // Line 6 of quick.toml is `samples = 300` in [nav2d.collect].
        assert_eq!(quick.lines().nth(5), Some("samples = 300"));
        for (edit, says) in [
            ("samples = 300\nmapz = 3", "mapz"),
            ("samples = \"many\"", "invalid type"),
            ("samples = -5", "samples"),
            ("samples = 300\ntemperature = 1.0", "temperature"),
        ] {
            let text = quick.replacen("samples = 300", edit, 1);
            let err = Profile::parse(&text, "mine.toml").unwrap_err().to_string();
            assert!(err.contains("mine.toml") && err.contains(says), "{err}");
            let (line, _) = position(&err).unwrap_or_else(|| panic!("no position: {err}"));
            assert!((6..=7).contains(&line), "{edit}: {err}");
        }
        // A bad value of the other task's section names the file, the section and line.
        let racing_line = quick.find("[racing.collect]").unwrap();
        let mut text = quick.to_string();
        let maps = racing_line + quick[racing_line..].find("maps = ").unwrap();
        text.replace_range(maps..maps + "maps = 30".len(), "maps = 0");
        let err = Profile::parse(&text, "mine.toml").unwrap_err().to_string();
        let line = text[..maps].lines().count() + 1;
        assert!(
            err.contains(&format!(
                "mine.toml: section `[racing.collect]`, line {line}"
            )),
            "{err}"
        );
        // The teacher's sections are named in full.
        let text = quick.replacen("iterations = ", "iterations = 0 #", 1);
        let err = Profile::parse(&text, "mine.toml").unwrap_err().to_string();
        assert!(
            err.contains("[nav2d.teacher.collect.teacher]") && err.contains("`iterations`"),
            "{err}"
        );
    }

    #[test]
    fn profile_files_are_capped_and_named() {
        if Path::new("/dev/zero").exists() {
            let err = Profile::resolve("/dev/zero").unwrap_err().to_string();
            assert!(
                err.contains("/dev/zero") && err.contains("not a regular file"),
                "{err}"
            );
        }
        let dir = std::env::temp_dir().join(format!("tmppi-profile-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("mine.toml");
        let quick = include_str!("../../../experiments/quick.toml");
        std::fs::write(&path, quick.replacen("name = \"quick\"", "", 1)).unwrap();
        let profile = Profile::resolve(path.to_str().unwrap()).unwrap();
        assert_eq!(profile.name, "mine");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Issue 38, "a profile name used as a path": `name = "../../escaped"` sent the
    /// default output folders outside `runs/`.
    #[test]
    fn a_profile_name_used_as_a_path_is_refused_naming_the_file_and_field() {
        let quick = include_str!("../../../experiments/quick.toml");
        let line = quick
            .lines()
            .position(|l| l.starts_with("name = "))
            .unwrap()
            + 1;
        for bad in ["../../escaped", "a/b", "..", ".", "a\\b", "a b", "/abs"] {
            let text = quick.replacen("name = \"quick\"", &format!("name = {bad:?}"), 1);
            let err = Profile::parse(&text, "mine.toml").unwrap_err().to_string();
            assert!(
                err.contains(&format!("mine.toml: line {line}: invalid `name`"))
                    && err.contains("plain name"),
                "{bad}: {err}"
            );
        }
        for good in ["my-profile_2.v1", "quick", "étude"] {
            let text = quick.replacen("name = \"quick\"", &format!("name = {good:?}"), 1);
            assert_eq!(Profile::parse(&text, "mine.toml").unwrap().name, good);
        }
        // A file without a name whose own name is not plain says so.
        let dir = std::env::temp_dir().join(format!("tmppi-profile-name-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("my profile.toml");
        std::fs::write(&path, quick.replacen("name = \"quick\"", "", 1)).unwrap();
        let err = Profile::resolve(path.to_str().unwrap())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("my profile.toml") && err.contains("gives no `name`"),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
