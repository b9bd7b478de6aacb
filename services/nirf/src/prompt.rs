//! `--prompt-point`, `--prompt-corners` and `--prompt-frame`: the operator's screen prompt,
//! shared by `nirf train` and `nirf detect`.

use anyhow::{Context, bail};
use clap::Args;
use nirf_field::screen_prompt::ScreenPrompt;

/// Where the screen is, for scenes where it is not found on its own (a wall as dark as the
/// panel, clutter, a screen off the image centre).
#[derive(Debug, Clone, Default, Args)]
pub struct PromptArgs {
    /// A pixel on the screen, `u,v`, in the frame of `--prompt-frame`.
    #[arg(long, value_name = "U,V", conflicts_with = "prompt_corners")]
    prompt_point: Option<String>,
    /// The screen's four corners, approximately and in any order around it,
    /// `u1,v1,u2,v2,u3,v3,u4,v4`, in the frame of `--prompt-frame`.
    #[arg(long, value_name = "U1,V1,...,U4,V4")]
    prompt_corners: Option<String>,
    /// The frame the prompt's pixels are in (default: the middle frame).
    #[arg(long, value_name = "K")]
    prompt_frame: Option<usize>,
}

/// `count` comma-separated numbers of `flag`.
fn numbers(flag: &str, text: &str, count: usize) -> anyhow::Result<Vec<f64>> {
    let values = text
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<Vec<_>, _>>()
        .with_context(|| format!("{flag} {text:?}: expected numbers separated by commas"))?;
    if values.len() != count {
        bail!(
            "{flag} {text:?}: expected {count} numbers, got {}",
            values.len()
        );
    }
    Ok(values)
}

impl PromptArgs {
    /// The prompt for a scan of `frames` frames, if one was given.
    pub fn prompt(&self, frames: usize) -> anyhow::Result<Option<ScreenPrompt>> {
        let frame = self.prompt_frame.unwrap_or(frames / 2);
        if let Some(text) = &self.prompt_point {
            let v = numbers("--prompt-point", text, 2)?;
            return Ok(Some(ScreenPrompt::Point {
                frame,
                pixel: [v[0], v[1]],
            }));
        }
        if let Some(text) = &self.prompt_corners {
            let v = numbers("--prompt-corners", text, 8)?;
            return Ok(Some(ScreenPrompt::Corners {
                frame,
                corners: [[v[0], v[1]], [v[2], v[3]], [v[4], v[5]], [v[6], v[7]]],
            }));
        }
        if self.prompt_frame.is_some() {
            bail!("--prompt-frame needs --prompt-point or --prompt-corners");
        }
        Ok(None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_point_and_corners_parse_into_the_middle_frame_by_default() {
        let args = PromptArgs {
            prompt_point: Some("80.5, 60".into()),
            ..PromptArgs::default()
        };
        assert_eq!(
            args.prompt(120).expect("parses"),
            Some(ScreenPrompt::Point {
                frame: 60,
                pixel: [80.5, 60.0]
            })
        );
        let args = PromptArgs {
            prompt_corners: Some("10,10,150,12,148,110,12,108".into()),
            prompt_frame: Some(3),
            ..PromptArgs::default()
        };
        let Some(ScreenPrompt::Corners { frame, corners }) = args.prompt(120).expect("parses")
        else {
            panic!("corners expected");
        };
        assert_eq!(frame, 3);
        assert_eq!(corners[2], [148.0, 110.0]);
    }

    #[test]
    fn wrong_counts_and_words_are_named() {
        let args = PromptArgs {
            prompt_corners: Some("1,2,3".into()),
            ..PromptArgs::default()
        };
        let err = args.prompt(10).expect_err("refused").to_string();
        assert!(
            err.contains("--prompt-corners") && err.contains("expected 8 numbers, got 3"),
            "{err}"
        );
        let args = PromptArgs {
            prompt_point: Some("left,top".into()),
            ..PromptArgs::default()
        };
        let err = format!("{:#}", args.prompt(10).expect_err("refused"));
        assert!(
            err.contains("--prompt-point") && err.contains("numbers"),
            "{err}"
        );
        let args = PromptArgs {
            prompt_frame: Some(2),
            ..PromptArgs::default()
        };
        assert!(
            args.prompt(10)
                .expect_err("refused")
                .to_string()
                .contains("--prompt-frame needs")
        );
        assert_eq!(PromptArgs::default().prompt(10).expect("parses"), None);
    }
}
