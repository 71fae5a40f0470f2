//! What a detection is about, apart from any dataset: 2D boxes in pixels, 3D box sizes, and
//! the object classes with their typical sizes (KITTI's types, which our labels, models and
//! results name).

/// The object types of KITTI's `label_2` files.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ObjectClass {
    /// `Car`.
    Car,
    /// `Van`.
    Van,
    /// `Truck`.
    Truck,
    /// `Pedestrian`.
    Pedestrian,
    /// `Person_sitting`.
    PersonSitting,
    /// `Cyclist`.
    Cyclist,
    /// `Tram`.
    Tram,
    /// `Misc`.
    Misc,
    /// `DontCare`: a region with unlabelled objects, to be ignored by training and evaluation.
    DontCare,
}

impl ObjectClass {
    /// Every class, in KITTI's documentation order.
    pub const ALL: [ObjectClass; 9] = [
        ObjectClass::Car,
        ObjectClass::Van,
        ObjectClass::Truck,
        ObjectClass::Pedestrian,
        ObjectClass::PersonSitting,
        ObjectClass::Cyclist,
        ObjectClass::Tram,
        ObjectClass::Misc,
        ObjectClass::DontCare,
    ];

    /// The class named exactly as in KITTI's files (case-sensitive, as KITTI's devkit is).
    pub fn parse(name: &str) -> Option<ObjectClass> {
        Self::ALL.into_iter().find(|c| c.name() == name)
    }

    /// Mean 3D size in metres over KITTI's 7481 training label files: used to place a
    /// detection's 3D centre from a distance measured to its bottom (docs/method.md §3) and as the
    /// dimensions of result files. DontCare has none; it gets the Car values.
    pub fn mean_dimensions(self) -> Dimensions {
        let (height, width, length) = match self {
            ObjectClass::Car | ObjectClass::DontCare => (1.526, 1.629, 3.884),
            ObjectClass::Van => (2.207, 1.902, 5.078),
            ObjectClass::Truck => (3.252, 2.585, 10.109),
            ObjectClass::Pedestrian => (1.761, 0.660, 0.842),
            ObjectClass::PersonSitting => (1.275, 0.595, 0.802),
            ObjectClass::Cyclist => (1.737, 0.597, 1.764),
            ObjectClass::Tram => (3.529, 2.544, 16.094),
            ObjectClass::Misc => (1.907, 1.514, 3.576),
        };
        Dimensions {
            height,
            width,
            length,
        }
    }

    /// The mean height of [`ObjectClass::mean_dimensions`].
    pub fn mean_height(self) -> f64 {
        self.mean_dimensions().height as f64
    }

    /// The name as written in KITTI's files.
    pub fn name(self) -> &'static str {
        match self {
            ObjectClass::Car => "Car",
            ObjectClass::Van => "Van",
            ObjectClass::Truck => "Truck",
            ObjectClass::Pedestrian => "Pedestrian",
            ObjectClass::PersonSitting => "Person_sitting",
            ObjectClass::Cyclist => "Cyclist",
            ObjectClass::Tram => "Tram",
            ObjectClass::Misc => "Misc",
            ObjectClass::DontCare => "DontCare",
        }
    }
}

impl std::fmt::Display for ObjectClass {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A 2D box in pixels, `left <= right`, `top <= bottom`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BBox {
    /// Leftmost pixel column.
    pub left: f32,
    /// Topmost pixel row.
    pub top: f32,
    /// Rightmost pixel column.
    pub right: f32,
    /// Bottom pixel row.
    pub bottom: f32,
}

impl BBox {
    /// `right - left`.
    pub fn width(&self) -> f32 {
        self.right - self.left
    }

    /// `bottom - top`.
    pub fn height(&self) -> f32 {
        self.bottom - self.top
    }

    /// Width times height, 0 for an empty box.
    pub fn area(&self) -> f32 {
        self.width().max(0.0) * self.height().max(0.0)
    }

    /// The centre `(u, v)` in pixels.
    pub fn center(&self) -> [f32; 2] {
        [
            0.5 * (self.left + self.right),
            0.5 * (self.top + self.bottom),
        ]
    }

    /// Intersection over union with `other`; 0 when both are empty.
    pub fn iou(&self, other: &BBox) -> f32 {
        let w = (self.right.min(other.right) - self.left.max(other.left)).max(0.0);
        let h = (self.bottom.min(other.bottom) - self.top.max(other.top)).max(0.0);
        let inter = w * h;
        let union = self.area() + other.area() - inter;
        if union > 0.0 {
            inter / union
        } else {
            0.0
        }
    }
}

/// 3D box size in metres, in KITTI's field order (height, width, length).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dimensions {
    /// Extent along the camera's y axis (down) before rotation.
    pub height: f32,
    /// Extent along z before rotation.
    pub width: f32,
    /// Extent along x before rotation.
    pub length: f32,
}
