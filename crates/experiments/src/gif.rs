//! Animated GIFs of an episode's observations, for looking at what a policy does.
//!
//! Each frame is the depth channel in the reference benchmark's 8-bit encoding
//! (`equirl_sim::render::encode_depth`: u8 = clip(d, 0, 0.32) · 255 / 0.4, so
//! near surfaces are dark and the table is light), shown through a grey
//! palette, upscaled by an integer factor with nearest-neighbour pixels so a
//! 32 or 64 px observation is visible. Row 0 is the top of the image, as in
//! the observation (docs/conventions.md).

use std::path::Path;

use equirl_sim::Observation;
use gif::{Encoder, Frame, Repeat};

use equirl_agents::error::AgentError;
use equirl_agents::io::write_atomic;
use equirl_agents::run::RunError;

/// Frame delay in hundredths of a second (5 frames per second).
pub const FRAME_DELAY_CS: u16 = 20;
/// The last frame stays this long, so the loop's restart is visible.
pub const LAST_FRAME_DELAY_CS: u16 = 100;

/// The upscaling factor that makes an H px observation about 256 px wide.
pub fn default_scale(obs_size: usize) -> usize {
    (256 / obs_size.max(1)).max(1)
}

/// Encodes `frames` (all of one size) as a looping GIF, each pixel repeated
/// `scale × scale` times.
pub fn encode_gif(frames: &[Observation], scale: usize) -> Result<Vec<u8>, RunError> {
    let first = frames
        .first()
        .ok_or_else(|| RunError::Usage("a GIF needs at least one observation".into()))?;
    let h = first.size;
    let scale = scale.max(1);
    let side = h * scale;
    let side16 = u16::try_from(side).map_err(|_| {
        RunError::Usage(format!(
            "a GIF side of {side} px (H = {h} × scale {scale}) exceeds 65535"
        ))
    })?;
    let palette: Vec<u8> = (0..=255u8).flat_map(|v| [v, v, v]).collect();
    let gif_error = |e: gif::EncodingError| RunError::Usage(format!("GIF encoding failed: {e}"));
    let mut bytes = Vec::new();
    {
        let mut encoder = Encoder::new(&mut bytes, side16, side16, &palette).map_err(gif_error)?;
        encoder.set_repeat(Repeat::Infinite).map_err(gif_error)?;
        for (i, obs) in frames.iter().enumerate() {
            if obs.size != h || obs.depth.len() != h * h {
                return Err(RunError::Usage(format!(
                    "observation {i} is {} px with {} depth values; the first is {h} px",
                    obs.size,
                    obs.depth.len()
                )));
            }
            let mut frame = Frame::from_indexed_pixels(
                side16,
                side16,
                upscale(&obs.depth_u8(), h, scale),
                None,
            );
            frame.delay = if i + 1 == frames.len() {
                LAST_FRAME_DELAY_CS
            } else {
                FRAME_DELAY_CS
            };
            encoder.write_frame(&frame).map_err(gif_error)?;
        }
    }
    Ok(bytes)
}

/// Writes [`encode_gif`]'s output to `path` atomically.
pub fn write_gif(path: &Path, frames: &[Observation], scale: usize) -> Result<(), RunError> {
    let bytes = encode_gif(frames, scale)?;
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| AgentError::io("create", parent, e))?;
    }
    Ok(write_atomic(path, &bytes)?)
}

/// Nearest-neighbour upscaling of an `h × h` image by `scale`.
fn upscale(pixels: &[u8], h: usize, scale: usize) -> Vec<u8> {
    let side = h * scale;
    let mut out = Vec::with_capacity(side * side);
    for row in pixels.chunks(h) {
        let wide: Vec<u8> = row
            .iter()
            .flat_map(|&p| std::iter::repeat_n(p, scale))
            .collect();
        for _ in 0..scale {
            out.extend_from_slice(&wide);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use equirl_sim::render::encode_depth;

    /// Frames decode back to the 8-bit depth codes, upscaled, in order, with
    /// the declared delays.
    #[test]
    fn frames_round_trip_through_a_decoder() {
        let h = 4;
        let frames: Vec<Observation> = (0..3)
            .map(|k| Observation {
                size: h,
                depth: (0..h * h).map(|i| (i + k) as f32 * 0.02).collect(),
                holding: k == 2,
                rgb: None,
            })
            .collect();
        let bytes = encode_gif(&frames, 3).unwrap();
        let mut options = gif::DecodeOptions::new();
        options.set_color_output(gif::ColorOutput::Indexed);
        let mut decoder = options.read_info(bytes.as_slice()).unwrap();
        assert_eq!((decoder.width(), decoder.height()), (12, 12));
        let mut k = 0;
        while let Some(frame) = decoder.read_next_frame().unwrap() {
            let obs = &frames[k];
            for r in 0..12 {
                for c in 0..12 {
                    let code = encode_depth(obs.depth[(r / 3) * h + c / 3]);
                    assert_eq!(frame.buffer[r * 12 + c], code, "frame {k} ({r}, {c})");
                }
            }
            let expected = if k == 2 {
                LAST_FRAME_DELAY_CS
            } else {
                FRAME_DELAY_CS
            };
            assert_eq!(frame.delay, expected);
            k += 1;
        }
        assert_eq!(k, 3);
        // The palette is grey: index i shows as (i, i, i).
        let palette = decoder.global_palette().unwrap();
        assert_eq!(&palette[3 * 200..3 * 201], &[200, 200, 200]);

        assert!(encode_gif(&[], 1).is_err());
        let mut odd = frames.clone();
        odd[1].size = 5;
        let e = encode_gif(&odd, 1).unwrap_err().to_string();
        assert!(e.contains("observation 1") && e.contains("4 px"), "{e}");
        assert_eq!(default_scale(32), 8);
        assert_eq!(default_scale(128), 2);
        assert_eq!(default_scale(512), 1);
    }
}
