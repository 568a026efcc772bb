//! The side-view RGB-D observation: determinism, the camera model against a hand-written
//! pinhole projection, depth against rapier's ray casts, the channel layout and holding
//! flag, every supported size, and that the top-down view is untouched by the option.

use equirl_sim::side_view::SideCamera;
use equirl_sim::{
    Env, EnvConfig, ExpertPlanner, GripperState, ObjectPose, ObsView, SceneLayout, TaskKind,
};

fn side(task: TaskKind, size: usize) -> EnvConfig {
    EnvConfig {
        obs_size: size,
        view: ObsView::Side,
        ..EnvConfig::for_task(task)
    }
}

/// The bits of every channel of the observations along `steps` expert steps from `seed`.
fn record(env: &mut Env, seed: u64, steps: usize) -> Vec<u32> {
    let mut planner = ExpertPlanner::for_env(env);
    let (obs, _) = env.reset(Some(seed));
    let mut bits: Vec<u32> = obs.to_channels().iter().map(|v| v.to_bits()).collect();
    for _ in 0..steps {
        let s = env.step(&planner.act(env)).unwrap();
        bits.extend(s.obs.to_channels().iter().map(|v| v.to_bits()));
        if s.terminated || s.truncated {
            break;
        }
    }
    bits
}

#[test]
fn side_view_is_deterministic() {
    for task in TaskKind::ALL {
        let a = record(&mut Env::new(side(task, 32)).unwrap(), 4, 6);
        let b = record(&mut Env::new(side(task, 32)).unwrap(), 4, 6);
        assert_eq!(a, b, "{task}: two runs of seed 4 differ");
        let c = record(&mut Env::new(side(task, 32)).unwrap(), 5, 6);
        assert_ne!(a, c, "{task}: seeds 4 and 5 gave the same observations");
        // Rendering twice the same state gives the same bytes.
        let mut env = Env::new(side(task, 32)).unwrap();
        env.reset(Some(4));
        let (x, y) = (env.observe(), env.observe());
        assert_eq!(x.to_channels(), y.to_channels());
    }
}

/// The camera written out by hand (not through `SideCamera`): eye (1, 0, 0.6), target
/// (0.45, 0, 0), up −x, so forward = (−0.55, 0, −0.6)/|…|, right = +y, up = right × forward;
/// 40° vertical field of view; pixel (r, c) spans [c, c+1] × [r, r+1], row 0 at the top.
struct Pinhole {
    n: f32,
    eye: [f32; 3],
    f: [f32; 3],
    s: [f32; 3],
    u: [f32; 3],
    t: f32,
}

impl Pinhole {
    fn new(n: usize) -> Self {
        let l = (0.55f32 * 0.55 + 0.6 * 0.6).sqrt();
        Self {
            n: n as f32,
            eye: [1.0, 0.0, 0.6],
            f: [-0.55 / l, 0.0, -0.6 / l],
            s: [0.0, 1.0, 0.0],
            u: [-0.6 / l, 0.0, 0.55 / l],
            t: 20f32.to_radians().tan(),
        }
    }

    fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
        a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    }

    /// (column, row) in continuous pixel coordinates.
    fn project(&self, p: [f32; 3]) -> [f32; 2] {
        let v = [p[0] - self.eye[0], p[1] - self.eye[1], p[2] - self.eye[2]];
        let z = Self::dot(v, self.f);
        let x = Self::dot(v, self.s) / (z * self.t);
        let y = Self::dot(v, self.u) / (z * self.t);
        [0.5 * self.n * (1.0 + x), 0.5 * self.n * (1.0 - y)]
    }
}

/// Convex hull (counter-clockwise in (col, row) coordinates) by the monotone chain.
fn hull(mut pts: Vec<[f32; 2]>) -> Vec<[f32; 2]> {
    pts.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let cross = |o: [f32; 2], a: [f32; 2], b: [f32; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut lower: Vec<[f32; 2]> = Vec::new();
    for &p in &pts {
        while lower.len() >= 2 && cross(lower[lower.len() - 2], lower[lower.len() - 1], p) <= 0.0 {
            lower.pop();
        }
        lower.push(p);
    }
    let mut upper: Vec<[f32; 2]> = Vec::new();
    for &p in pts.iter().rev() {
        while upper.len() >= 2 && cross(upper[upper.len() - 2], upper[upper.len() - 1], p) <= 0.0 {
            upper.pop();
        }
        upper.push(p);
    }
    lower.pop();
    upper.pop();
    lower.extend(upper);
    lower
}

/// Signed distance (pixels) of `p` inside the counter-clockwise hull (negative outside).
fn inside_by(h: &[[f32; 2]], p: [f32; 2]) -> f32 {
    (0..h.len())
        .map(|i| {
            let (a, b) = (h[i], h[(i + 1) % h.len()]);
            let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
            ((p[1] - a[1]) * ex - (p[0] - a[0]) * ey) / (ex * ex + ey * ey).sqrt()
        })
        .fold(f32::INFINITY, f32::min)
}

#[test]
fn the_cube_appears_where_the_pinhole_model_puts_it() {
    let n = 128;
    let mut env = Env::new(side(TaskKind::BlockStacking, n)).unwrap();
    let (yaw, centre) = (0.4f32, [0.5f32, 0.06, 0.025]);
    let layout = SceneLayout {
        task: TaskKind::BlockStacking,
        gripper: GripperState {
            position: [0.36, 0.12, 0.15],
            yaw: 0.0,
            open_ratio: 1.0,
        },
        objects: vec![
            ObjectPose::upright(centre, yaw),
            ObjectPose::upright([0.36, -0.1, 0.025], -0.2),
        ],
        drawer_extension: 0.0,
    };
    let (obs, _) = env.reset_to(&layout).unwrap();
    let rgb = obs.rgb.as_ref().unwrap();
    let nn = n * n;
    let red = |i: usize| {
        let (r, g, b) = (rgb[i], rgb[nn + i], rgb[2 * nn + i]);
        r > 0.25 && r > 2.5 * g && r > 2.5 * b
    };
    let cam = Pinhole::new(n);
    let (s, c) = yaw.sin_cos();
    let h = 0.025;
    let corners: Vec<[f32; 2]> = (0..8)
        .map(|k| {
            let sg = |bit: usize| if k & bit == 0 { -h } else { h };
            let (x, y, z) = (sg(1), sg(2), sg(4));
            let p = [
                centre[0] + c * x - s * y,
                centre[1] + s * x + c * y,
                centre[2] + z,
            ];
            cam.project(p)
        })
        .collect();
    let hull = hull(corners);
    // A convex body projects onto the hull of its projected corners: every pixel whose
    // centre is inside it (by more than rounding) shows the cube, none outside does.
    let (mut inside, mut wrong) = (0, Vec::new());
    for i in 0..nn {
        let p = [(i % n) as f32 + 0.5, (i / n) as f32 + 0.5];
        let d = inside_by(&hull, p);
        if d > 0.01 {
            inside += 1;
        }
        if (d > 0.01 && !red(i)) || (d < -0.01 && red(i)) {
            wrong.push((i / n, i % n, d));
        }
    }
    assert!(inside > 100, "the cube covers only {inside} pixels");
    assert!(
        wrong.is_empty(),
        "pixels (row, col, inside by) off: {wrong:?}"
    );
    // The projected centre's pixel shows the cube's front at the expected depth.
    let [pc, pr] = cam.project(centre);
    let i = pr as usize * n + pc as usize;
    assert!(red(i));
    assert!(
        obs.depth[i] > 0.5 && obs.depth[i] < 0.75,
        "{}",
        obs.depth[i]
    );
    // The green cube B is there too, and so is the dark grey gripper.
    let green = (0..nn).filter(|&i| rgb[nn + i] > 2.0 * rgb[i]).count();
    assert!(green > 50, "{green} green pixels");
    let dark = (0..nn)
        .filter(|&i| (0..3).all(|k| rgb[k * nn + i] < 0.25))
        .count();
    assert!(dark > 30, "{dark} gripper pixels");
}

#[test]
fn side_depth_matches_ray_casting() {
    let mut worst = 0.0f32;
    for task in TaskKind::ALL {
        let mut env = Env::new(side(task, 48)).unwrap();
        let mut planner = ExpertPlanner::for_env(&env);
        env.reset(Some(11));
        for step in 0..8 {
            let raster = env.render_side(false).depth;
            let rays = env.raycast_side_depth();
            let errors: Vec<(usize, f32, f32)> = raster
                .iter()
                .zip(&rays)
                .enumerate()
                .map(|(i, (a, b))| (i, *a, *b))
                .collect();
            let max = errors
                .iter()
                .map(|(_, a, b)| (a - b).abs())
                .fold(0.0, f32::max);
            worst = worst.max(max);
            let bad: Vec<_> = errors
                .iter()
                .filter(|(_, a, b)| (a - b).abs() > 1e-3)
                .collect();
            assert!(
                bad.is_empty(),
                "{task} step {step}: {} pixels differ by more than 1 mm (index, raster, rays): \
                 {:?}",
                bad.len(),
                &bad[..bad.len().min(8)]
            );
            let a = planner.act(&env);
            if env.step(&a).unwrap().terminated {
                break;
            }
        }
    }
    eprintln!("side-view depth vs ray casts: max |error| {worst:e} m");
}

#[test]
fn channels_are_rgb_depth_then_the_holding_flag() {
    let n = 32;
    let mut env = Env::new(side(TaskKind::BlockInBowl, n)).unwrap();
    let mut planner = ExpertPlanner::for_env(&env);
    let (obs, _) = env.reset(Some(2));
    assert_eq!((obs.channels(), obs.view()), (5, ObsView::Side));
    let ch = obs.to_channels();
    assert_eq!(ch.len(), 5 * n * n);
    assert_eq!(&ch[..3 * n * n], &obs.rgb.as_ref().unwrap()[..]);
    assert_eq!(&ch[3 * n * n..4 * n * n], &obs.depth[..]);
    assert!(ch[4 * n * n..].iter().all(|&v| v == 0.0));
    assert!(ch[..3 * n * n].iter().all(|&v| (0.0..=1.0).contains(&v)));
    let mut held = false;
    for _ in 0..50 {
        let s = env.step(&planner.act(&env)).unwrap();
        let ch = s.obs.to_channels();
        let flag = &ch[4 * n * n..];
        assert!(
            flag.iter()
                .all(|&v| v == if s.obs.holding { 1.0 } else { 0.0 })
        );
        held |= s.obs.holding;
        if s.terminated || s.truncated {
            break;
        }
    }
    assert!(held, "the expert never held the cube");
}

#[test]
fn every_supported_size_renders_the_table_everywhere() {
    for n in [24, 25, 32, 64, 128] {
        let mut env = Env::new(side(TaskKind::DrawerOpening, n)).unwrap();
        let (obs, _) = env.reset(Some(0));
        assert_eq!(
            (obs.depth.len(), obs.rgb.as_ref().unwrap().len()),
            (n * n, 3 * n * n)
        );
        // Every ray meets the table or an object: no background, depths 0.4–1.4 m.
        assert!(
            obs.depth.iter().all(|&d| (0.4..1.4).contains(&d)),
            "{n} px: depth range {:?}",
            obs.depth
                .iter()
                .fold((f32::MAX, f32::MIN), |(a, b), &d| (a.min(d), b.max(d)))
        );
        let cam = SideCamera::new(n);
        assert_eq!(env.side_camera(), cam);
        // The image centre sees the workspace centre on the table (0.8139 m away) unless an
        // object is in front of it.
        let centre = obs.depth[(n / 2) * n + n / 2];
        assert!(centre <= 0.8140, "{n} px: centre depth {centre}");
    }
}

#[test]
fn the_top_down_view_is_untouched_by_the_option() {
    let task = TaskKind::BlockStacking;
    let top = EnvConfig {
        obs_size: 32,
        ..EnvConfig::for_task(task)
    };
    assert_eq!(top.view, ObsView::TopDown);
    let mut a = Env::new(top.clone()).unwrap();
    let mut b = Env::new(side(task, 32)).unwrap();
    let mut check = Env::new(top.clone()).unwrap();
    let mut planner = ExpertPlanner::for_env(&a);
    let (oa, _) = a.reset(Some(3));
    b.reset(Some(3));
    assert_eq!((oa.channels(), oa.rgb.is_none()), (2, true));
    for _ in 0..12 {
        let action = planner.act(&a);
        let sa = a.step(&action).unwrap();
        let sb = b.step(&action).unwrap();
        // Rendering does not touch the physics: the same scene, whatever the view.
        assert_eq!(a.layout(), b.layout());
        assert_eq!(
            (sa.reward, sa.terminated, sa.info),
            (sb.reward, sb.terminated, sb.info)
        );
        assert_eq!(sa.obs.holding, sb.obs.holding);
        // The top-down env still observes the 2-channel heightmap, which is what a
        // top-down env rebuilt from the side env's scene observes (fingers painted at the
        // measured opening, so compared away from them: the depths of the objects).
        assert_eq!((sa.obs.channels(), sa.obs.rgb.is_none()), (2, true));
        let (oc, _) = check.reset_to(&b.layout()).unwrap();
        let (pa, pc) = (sa.obs.depth.iter(), oc.depth.iter());
        let differ = pa
            .zip(pc)
            .filter(|(x, y)| (*x - *y).abs() > 1e-6 && **x != 0.0 && **y != 0.0)
            .count();
        assert_eq!(differ, 0);
        if sa.terminated || sa.truncated {
            break;
        }
    }
}

#[test]
fn view_names_round_trip_and_top_down_configs_serialize_as_before() {
    for v in ObsView::ALL {
        assert_eq!(v.name().parse::<ObsView>().unwrap(), v);
        assert_eq!(v.channels(), v.channel_names().len());
    }
    let err = "front".parse::<ObsView>().unwrap_err().to_string();
    assert!(err.contains("front") && err.contains("top-down") && err.contains("side"));
    let top = serde_json::to_value(EnvConfig::default()).unwrap();
    assert!(top.get("view").is_none(), "{top}");
    let s = serde_json::to_value(side(TaskKind::BlockInBowl, 128)).unwrap();
    assert_eq!(s["view"], "side");
    let back: EnvConfig = serde_json::from_value(s).unwrap();
    assert_eq!(back.view, ObsView::Side);
    let old: EnvConfig = serde_json::from_value(top).unwrap();
    assert_eq!(old, EnvConfig::default());
    // Top-down observations serialize without a colour field.
    let mut env = Env::new(EnvConfig {
        obs_size: 24,
        ..EnvConfig::default()
    })
    .unwrap();
    let obs = serde_json::to_value(env.reset(Some(0)).0).unwrap();
    assert!(obs.get("rgb").is_none());
}

#[test]
fn crops_cut_every_channel_alike() {
    let mut env = Env::new(side(TaskKind::BlockInBowl, 38)).unwrap();
    let (obs, _) = env.reset(Some(0));
    let crop = obs.crop(3, 5, 32);
    assert_eq!(
        (crop.size, crop.channels(), crop.holding),
        (32, 5, obs.holding)
    );
    let (full, cut) = (obs.to_channels(), crop.to_channels());
    for ch in 0..5 {
        for r in 0..32 {
            for c in 0..32 {
                assert_eq!(
                    cut[ch * 32 * 32 + r * 32 + c],
                    full[ch * 38 * 38 + (r + 3) * 38 + c + 5]
                );
            }
        }
    }
    assert_eq!(obs.centre_crop(32), obs.crop(3, 3, 32));
    assert_eq!(obs.centre_crop(38), obs);
}

#[test]
fn vector_envs_play_side_view_episodes() {
    use equirl_sim::{VecEnv, expert_policy, run_episodes, stack_observations};
    let n = 24;
    let config = side(TaskKind::BlockInBowl, n);
    let mut envs = VecEnv::new(config.clone(), 2, 1).unwrap();
    let (obs, _) = envs.reset(0);
    assert!(obs.iter().all(|o| o.channels() == 5));
    assert_eq!(stack_observations(&obs).len(), 2 * 5 * n * n);
    let eps = run_episodes(
        &mut envs,
        &[0, 1],
        true,
        expert_policy(&config, 2),
        |_, _| {},
    )
    .unwrap();
    for e in &eps {
        assert!(
            e.terminated,
            "the expert should succeed in the side view too"
        );
        let last = e.observations.last().unwrap();
        assert_eq!(last.rgb.as_ref().map(Vec::len), Some(3 * n * n));
    }
    // The same episodes as one env plays them.
    let mut env = Env::new(config).unwrap();
    let (first, _) = env.reset(Some(1));
    assert_eq!(eps[1].observations[0], first);
}

/// `Observation::stack` lays observations out as a `[n, C, H, H]` batch of their own
/// channel layouts, for either view, and refuses to mix views.
#[test]
fn observations_stack_into_a_batch_of_their_channels() {
    use equirl_sim::Observation;
    for view in [ObsView::TopDown, ObsView::Side] {
        let mut env = Env::new(EnvConfig {
            obs_size: 24,
            view,
            ..EnvConfig::for_task(TaskKind::BlockInBowl)
        })
        .unwrap();
        let (a, _) = env.reset(Some(1));
        let (b, _) = env.reset(Some(2));
        let mut out = vec![7.0; 3];
        let c = Observation::stack([&a, &b], &mut out);
        assert_eq!(c, view.channels());
        assert_eq!(out, [a.to_channels(), b.to_channels()].concat());
        assert_eq!(Observation::stack(std::iter::empty(), &mut out), 0);
        assert!(out.is_empty());
    }
    let first = |config| Env::new(config).unwrap().reset(Some(0)).0;
    let top = first(EnvConfig::for_task(TaskKind::BlockInBowl));
    let side = first(side(TaskKind::BlockInBowl, top.size));
    let mixed = std::panic::catch_unwind(|| Observation::stack([&top, &side], &mut Vec::new()));
    assert!(mixed.is_err(), "a top-down and a side observation stacked");
}
