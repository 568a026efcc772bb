//! [`Scene`]: the one owner of the rapier world state of an environment.
//!
//! Every environment builds a fresh `Scene` at reset, inserting bodies in a fixed order, so
//! the same layout always yields the same handles and bitwise the same trajectory.

use rapier3d::prelude::*;

/// Physics time step in seconds (default of the reference simulator: 1/240 s).
pub const DT: f32 = 1.0 / 240.0;
/// Rapier's characteristic length in metres: our objects are centimetre-sized, and rapier's
/// default of 1 m makes its contact tolerances far too loose for grasping.
pub const LENGTH_UNIT: f32 = 0.05;
/// Gravity along −z in m/s².
pub const GRAVITY: f32 = 9.81;

/// Collision-group bits: what may touch what.
pub mod groups {
    use rapier3d::prelude::Group;
    /// The table (a fixed slab below z = 0).
    pub const TABLE: Group = Group::GROUP_1;
    /// The gripper's finger pads.
    pub const GRIPPER: Group = Group::GROUP_2;
    /// Task objects: cubes, bowl, cabinet, drawer.
    pub const OBJECT: Group = Group::GROUP_3;
}

/// Interaction groups of a collider in each role. Fingers touch objects only (not the table,
/// which a free-floating gripper at the workspace floor would otherwise dig into, and not each
/// other); objects touch everything.
pub fn interaction(role: Group) -> InteractionGroups {
    let filter = if role == groups::GRIPPER || role == groups::TABLE {
        groups::OBJECT
    } else {
        groups::TABLE | groups::GRIPPER | groups::OBJECT
    };
    InteractionGroups::new(role, filter, InteractionTestMode::And)
}

/// Contact filter for the fast grasp mode: while an object is attached by the grasp
/// constraint, contacts between the finger pads and that object stay visible (for the
/// holding flag) but are not solved, so the fingers cannot fight the constraint.
#[derive(Debug, Clone, Default)]
pub struct GraspFilter {
    /// The finger-pad colliders.
    pub pads: Vec<ColliderHandle>,
    /// The body held by the constraint, if any.
    pub attached: Option<RigidBodyHandle>,
}

impl PhysicsHooks for GraspFilter {
    fn filter_contact_pair(&self, context: &PairFilterContext) -> Option<SolverFlags> {
        if let Some(held) = self.attached {
            let pad1 = self.pads.contains(&context.collider1);
            let pad2 = self.pads.contains(&context.collider2);
            if (pad1 && context.rigid_body2 == Some(held))
                || (pad2 && context.rigid_body1 == Some(held))
            {
                return Some(SolverFlags::empty());
            }
        }
        Some(SolverFlags::COMPUTE_RIGID_IMPULSES)
    }
}

/// The rapier world of one environment: sets, pipeline and integration parameters, with one
/// [`Scene::step`]. `dt` and `length_unit` are set here once.
pub struct Scene {
    /// All rapier state (bodies, colliders, joints, pipelines).
    pub world: PhysicsWorld,
    /// The contact filter used by the fast grasp mode.
    pub hooks: GraspFilter,
    /// The table body (fixed).
    pub table: RigidBodyHandle,
    /// Colliders the palm cannot push the fingers into (the cabinet and drawer box): a real
    /// arm is stopped by them, while a kinematic palm would drag the fingers through.
    pub blockers: Vec<ColliderHandle>,
}

impl Scene {
    /// An empty world with the table slab (top face at z = 0), `dt` 1/240 s and
    /// `length_unit` 0.05 m; `solver_iterations` is rapier's `num_solver_iterations`.
    #[must_use]
    pub fn new(solver_iterations: usize) -> Self {
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -GRAVITY);
        world.integration_parameters.dt = DT;
        world.integration_parameters.length_unit = LENGTH_UNIT;
        world.integration_parameters.num_solver_iterations = solver_iterations.max(1);
        let table =
            world.insert_body(RigidBodyBuilder::fixed().translation(Vector::new(0.45, 0.0, -0.05)));
        world.insert_collider(
            ColliderBuilder::cuboid(1.0, 1.0, 0.05)
                .friction(0.8)
                .collision_groups(interaction(groups::TABLE)),
            Some(table),
        );
        Self {
            world,
            hooks: GraspFilter::default(),
            table,
            blockers: Vec::new(),
        }
    }

    /// Advances the world by one `dt`.
    pub fn step(&mut self) {
        self.world.step_with_events(&self.hooks, &());
    }

    /// Whether any collider of body `a` and any collider of body `b` have a contact point
    /// closer than `tolerance` metres (negative distances are penetrations).
    pub fn touching(&self, a: RigidBodyHandle, b: RigidBodyHandle, tolerance: f32) -> bool {
        let (Some(body_a), Some(body_b)) = (self.world.bodies.get(a), self.world.bodies.get(b))
        else {
            return false;
        };
        body_a.colliders().iter().any(|&ca| {
            body_b
                .colliders()
                .iter()
                .any(|&cb| self.colliders_touching(ca, cb, tolerance))
        })
    }

    /// Whether colliders `a` and `b` have a contact point closer than `tolerance` metres.
    pub fn colliders_touching(&self, a: ColliderHandle, b: ColliderHandle, tolerance: f32) -> bool {
        self.world.contact_pair(a, b).is_some_and(|pair| {
            pair.manifolds()
                .iter()
                .any(|m| m.points.iter().any(|p| p.dist < tolerance))
        })
    }
}
