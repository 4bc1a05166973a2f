//! `scene.glb`: glTF 2.0 binary written with the `gltf` crate's JSON types. y up, metres; one root node
//! `scene` carries the rotation from the recording's world (up = the support-plane normal, usually z) to y
//! up; below it each object is a node `<category>_<track>` at `world_from_object` with `extras`, a visual
//! child (marching-cubes mesh with normals and vertex colors) and collision children
//! `<name>-hull<k>-convcolonly` (the Godot import suffix) tagged with the OMI physics extensions.
//!
//! Pinned physics extensions (Open Metaverse Interoperability group, as published in
//! github.com/omigroup/gltf-extensions, 2024 schemas): `OMI_physics_shape` (document-level `shapes`,
//! `type: "convex"` referencing a mesh) and `OMI_physics_body` (per node: `motion` with `type: "dynamic"`,
//! `mass`, `centerOfMass`, `inertiaDiagonal`, `inertiaOrientation` on the object node; `collider` with the
//! shape index on each collision child; `type: "static"` on the support plane).

use std::collections::BTreeMap;

use gltf::json;
use json::validation::Checked::Valid;
use json::validation::USize64;
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use serde_json::{Value, json as js};

use crate::mesh::TriangleMesh;

/// Name of the physics shape extension used.
pub const OMI_PHYSICS_SHAPE: &str = "OMI_physics_shape";
/// Name of the physics body extension used.
pub const OMI_PHYSICS_BODY: &str = "OMI_physics_body";
/// Suffix of collision-only nodes (Godot's glTF importer convention).
pub const COLLISION_SUFFIX: &str = "-convcolonly";

/// One object to write.
#[derive(Debug, Clone)]
pub struct GlbObject {
    /// Node name (`<category>_<track>`).
    pub name: String,
    /// Pose of the object frame in the recording's world, metres.
    pub world_from_object: Isometry3<f64>,
    /// Visual mesh, object frame, metres.
    pub visual: TriangleMesh,
    /// Linear RGB vertex colors in [0, 1] (same length as the vertices), if observed.
    pub colors: Option<Vec<[f32; 3]>>,
    /// Convex collision pieces, object frame, metres.
    pub hulls: Vec<TriangleMesh>,
    /// Mass properties for the physics body, if known.
    pub mass: Option<GlbMass>,
    /// Free-form extras (category, track id, latent, ...).
    pub extras: Value,
}

/// Mass properties of an object node (OMI_physics_body `motion`).
#[derive(Debug, Clone, Copy)]
pub struct GlbMass {
    /// Mass, kg.
    pub mass_kg: f64,
    /// Centre of mass, object frame, metres.
    pub center_of_mass: [f64; 3],
    /// Principal moments of inertia, kg·m².
    pub inertia_diagonal: [f64; 3],
    /// Rotation of the principal axes in the object frame.
    pub inertia_orientation: UnitQuaternion<f64>,
}

/// A static box collider for the support plane.
#[derive(Debug, Clone, Copy)]
pub struct GlbSupport {
    /// Pose of the box centre in the world (its z axis along the plane normal).
    pub world_from_box: Isometry3<f64>,
    /// Full box size, metres.
    pub size: [f64; 3],
}

/// The rotation from a world whose up axis is `up` to glTF's y-up frame.
pub fn y_up_from_world(up: &Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::rotation_between(up, &Vector3::y()).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
    })
}

struct Builder {
    root: json::Root,
    bin: Vec<u8>,
}

impl Builder {
    fn view(
        &mut self,
        bytes: &[u8],
        target: json::buffer::Target,
    ) -> json::Index<json::buffer::View> {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        let offset = self.bin.len();
        self.bin.extend_from_slice(bytes);
        self.root.push(json::buffer::View {
            buffer: json::Index::new(0),
            byte_length: USize64::from(bytes.len()),
            byte_offset: Some(USize64::from(offset)),
            byte_stride: None,
            extensions: None,
            extras: Default::default(),
            name: None,
            target: Some(Valid(target)),
        })
    }

    fn accessor(
        &mut self,
        view: json::Index<json::buffer::View>,
        count: usize,
        component: json::accessor::ComponentType,
        type_: json::accessor::Type,
        min_max: Option<(Value, Value)>,
    ) -> json::Index<json::Accessor> {
        let (min, max) = match min_max {
            Some((a, b)) => (Some(a), Some(b)),
            None => (None, None),
        };
        self.root.push(json::Accessor {
            buffer_view: Some(view),
            byte_offset: Some(USize64(0)),
            count: USize64::from(count),
            component_type: Valid(json::accessor::GenericComponentType(component)),
            extensions: None,
            extras: Default::default(),
            type_: Valid(type_),
            min,
            max,
            name: None,
            normalized: false,
            sparse: None,
        })
    }

    fn mesh(
        &mut self,
        mesh: &TriangleMesh,
        colors: Option<&[[f32; 3]]>,
        material: Option<json::Index<json::Material>>,
        name: &str,
    ) -> json::Index<json::Mesh> {
        use json::accessor::{ComponentType, Type};
        let positions: Vec<[f32; 3]> = mesh
            .vertices
            .iter()
            .map(|p| [p.x as f32, p.y as f32, p.z as f32])
            .collect();
        let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
        for p in &positions {
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        let bytes: Vec<u8> = positions
            .iter()
            .flatten()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let view = self.view(&bytes, json::buffer::Target::ArrayBuffer);
        let pos = self.accessor(
            view,
            positions.len(),
            ComponentType::F32,
            Type::Vec3,
            Some((js!(lo), js!(hi))),
        );
        let mut attributes = BTreeMap::new();
        attributes.insert(Valid(json::mesh::Semantic::Positions), pos);
        if mesh.normals.len() == mesh.vertices.len() {
            let bytes: Vec<u8> = mesh
                .normals
                .iter()
                .flat_map(|n| {
                    let n = n.try_normalize(1e-12).unwrap_or_else(Vector3::y);
                    [n.x as f32, n.y as f32, n.z as f32]
                })
                .flat_map(|v| v.to_le_bytes())
                .collect();
            let view = self.view(&bytes, json::buffer::Target::ArrayBuffer);
            let acc = self.accessor(
                view,
                mesh.normals.len(),
                ComponentType::F32,
                Type::Vec3,
                None,
            );
            attributes.insert(Valid(json::mesh::Semantic::Normals), acc);
        }
        if let Some(colors) = colors.filter(|c| c.len() == mesh.vertices.len()) {
            let bytes: Vec<u8> = colors
                .iter()
                .flatten()
                .flat_map(|v| v.clamp(0.0, 1.0).to_le_bytes())
                .collect();
            let view = self.view(&bytes, json::buffer::Target::ArrayBuffer);
            let acc = self.accessor(view, colors.len(), ComponentType::F32, Type::Vec3, None);
            attributes.insert(Valid(json::mesh::Semantic::Colors(0)), acc);
        }
        let bytes: Vec<u8> = mesh
            .triangles
            .iter()
            .flatten()
            .flat_map(|i| i.to_le_bytes())
            .collect();
        let view = self.view(&bytes, json::buffer::Target::ElementArrayBuffer);
        let indices = self.accessor(
            view,
            mesh.triangles.len() * 3,
            ComponentType::U32,
            Type::Scalar,
            None,
        );
        self.root.push(json::Mesh {
            extensions: None,
            extras: Default::default(),
            name: Some(name.into()),
            primitives: vec![json::mesh::Primitive {
                attributes,
                extensions: None,
                extras: Default::default(),
                indices: Some(indices),
                material,
                mode: Valid(json::mesh::Mode::Triangles),
                targets: None,
            }],
            weights: None,
        })
    }

    fn node(&mut self, node: json::Node) -> json::Index<json::Node> {
        self.root.push(node)
    }
}

fn empty_node(name: String) -> json::Node {
    json::Node {
        camera: None,
        children: None,
        extensions: None,
        extras: Default::default(),
        matrix: None,
        mesh: None,
        name: Some(name),
        rotation: None,
        scale: None,
        translation: None,
        skin: None,
        weights: None,
    }
}

fn pose_of(node: &mut json::Node, pose: &Isometry3<f64>) {
    let t = pose.translation.vector;
    let q = pose.rotation.coords;
    node.translation = Some([t.x as f32, t.y as f32, t.z as f32]);
    node.rotation = Some(json::scene::UnitQuaternion([
        q.x as f32, q.y as f32, q.z as f32, q.w as f32,
    ]));
}

fn node_extension(node: &mut json::Node, body: Value) {
    let mut others = serde_json::Map::new();
    others.insert(OMI_PHYSICS_BODY.into(), body);
    node.extensions = Some(json::extensions::scene::Node { others });
}

fn raw_extras(value: &Value) -> json::Extras {
    serde_json::value::to_raw_value(value).ok()
}

fn material(builder: &mut Builder, name: &str, rgb: [f32; 3]) -> json::Index<json::Material> {
    builder.root.push(json::Material {
        name: Some(name.into()),
        pbr_metallic_roughness: json::material::PbrMetallicRoughness {
            base_color_factor: json::material::PbrBaseColorFactor([rgb[0], rgb[1], rgb[2], 1.0]),
            metallic_factor: json::material::StrengthFactor(0.0),
            roughness_factor: json::material::StrengthFactor(0.8),
            ..Default::default()
        },
        double_sided: false,
        ..Default::default()
    })
}

/// The GLB bytes of a scene: objects under a root node rotating the world (with unit `up`) to y up, and
/// an optional static support box.
pub fn scene_glb(
    objects: &[GlbObject],
    support: Option<&GlbSupport>,
    up: &Vector3<f64>,
) -> Vec<u8> {
    let mut b = Builder {
        root: json::Root::default(),
        bin: Vec::new(),
    };
    b.root.asset = json::Asset {
        generator: Some(format!("sdfest {}", env!("CARGO_PKG_VERSION"))),
        ..Default::default()
    };
    let white = material(&mut b, "observed", [1.0, 1.0, 1.0]);
    let collider_material = material(&mut b, "collider", [0.2, 0.6, 1.0]);
    let mut shapes: Vec<Value> = Vec::new();
    let mut children = Vec::new();
    for o in objects {
        let node = object_node(&mut b, o, white, collider_material, &mut shapes);
        children.push(node);
    }
    if let Some(s) = support {
        let half = s.size.map(|v| v / 2.0);
        shapes.push(js!({"type": "box", "box": {"size": s.size}}));
        let mut node = empty_node("support_plane-colonly".into());
        pose_of(&mut node, &s.world_from_box);
        node_extension(
            &mut node,
            js!({"motion": {"type": "static"}, "collider": {"shape": shapes.len() - 1}}),
        );
        node.extras = raw_extras(&js!({"half_extents_m": half}));
        children.push(b.node(node));
    }
    let mut root = empty_node("scene".into());
    let q = y_up_from_world(up).coords;
    root.rotation = Some(json::scene::UnitQuaternion([
        q.x as f32, q.y as f32, q.z as f32, q.w as f32,
    ]));
    root.children = Some(children);
    root.extras = raw_extras(&js!({"world_up": [up.x, up.y, up.z]}));
    let root_index = b.node(root);
    b.root.push(json::Scene {
        extensions: None,
        extras: Default::default(),
        name: Some("sdfest".into()),
        nodes: vec![root_index],
    });
    b.root.scene = Some(json::Index::new(0));
    if !shapes.is_empty() {
        let mut others = serde_json::Map::new();
        others.insert(OMI_PHYSICS_SHAPE.into(), js!({"shapes": shapes}));
        b.root.extensions = Some(json::extensions::root::Root { others });
        b.root.extensions_used = vec![OMI_PHYSICS_SHAPE.into(), OMI_PHYSICS_BODY.into()];
    }
    into_glb(b)
}

/// The GLB container of a finished document: header, JSON chunk, BIN chunk (glTF 2.0 §4.4), each padded
/// to 4 bytes.
fn into_glb(mut b: Builder) -> Vec<u8> {
    while !b.bin.len().is_multiple_of(4) {
        b.bin.push(0);
    }
    b.root.push(json::Buffer {
        byte_length: USize64::from(b.bin.len()),
        extensions: None,
        extras: Default::default(),
        name: None,
        uri: None,
    });
    let mut json_bytes = json::serialize::to_vec(&b.root).unwrap_or_default();
    while !json_bytes.len().is_multiple_of(4) {
        json_bytes.push(b' ');
    }
    // GLB container: header, JSON chunk, BIN chunk (glTF 2.0 §4.4).
    let total = 12 + 8 + json_bytes.len() + 8 + b.bin.len();
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(json_bytes.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json_bytes);
    out.extend_from_slice(&(b.bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&b.bin);
    out
}

/// An object's node: its visual mesh, one `-convcolonly` child per convex piece (each also an OMI physics
/// shape, appended to `shapes`), its pose, extras and mass properties.
fn object_node(
    b: &mut Builder,
    o: &GlbObject,
    white: json::Index<json::Material>,
    collider_material: json::Index<json::Material>,
    shapes: &mut Vec<Value>,
) -> json::Index<json::Node> {
    let visual_material = if o.colors.is_some() {
        white
    } else {
        material(b, &format!("{}-gray", o.name), [0.7, 0.7, 0.7])
    };
    let visual_mesh = b.mesh(
        &o.visual,
        o.colors.as_deref(),
        Some(visual_material),
        &o.name,
    );
    let mut visual = empty_node(format!("{}-visual", o.name));
    visual.mesh = Some(visual_mesh);
    let mut kids = vec![b.node(visual)];
    for (k, hull) in o.hulls.iter().enumerate() {
        let name = format!("{}-hull{k}", o.name);
        let mesh = b.mesh(hull, None, Some(collider_material), &name);
        shapes.push(js!({"type": "convex", "convex": {"mesh": mesh.value()}}));
        let mut node = empty_node(format!("{name}{COLLISION_SUFFIX}"));
        // Godot's importer turns the mesh of a `-convcolonly` node into its collision shape.
        node.mesh = Some(mesh);
        node_extension(&mut node, js!({"collider": {"shape": shapes.len() - 1}}));
        kids.push(b.node(node));
    }
    let mut node = empty_node(o.name.clone());
    pose_of(&mut node, &o.world_from_object);
    node.children = Some(kids);
    node.extras = raw_extras(&o.extras);
    if let Some(GlbMass {
        mass_kg: mass,
        center_of_mass: com,
        inertia_diagonal: inertia,
        inertia_orientation: axes,
    }) = &o.mass
    {
        let q = axes.coords;
        node_extension(
            &mut node,
            js!({"motion": {
                "type": "dynamic",
                "mass": mass,
                "centerOfMass": com,
                "inertiaDiagonal": inertia,
                "inertiaOrientation": [q.x, q.y, q.z, q.w],
            }}),
        );
    }
    b.node(node)
}
