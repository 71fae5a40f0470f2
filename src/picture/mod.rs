//! Everything the project draws, apart from what it computes: annotated frames and bird's-eye
//! views of detections ([`visualize`]), charts with axes and legends ([`plot`]) and the
//! evaluation's figures built on them ([`figures`]), contact sheets of a dataset's frames
//! ([`sheet`]); pixels, lines and markers (`draw`) and text in the embedded TrueType font
//! (`text`) under them.

#[doc(hidden)]
pub mod draw;
pub mod figures;
pub mod plot;
pub mod sheet;
pub(crate) mod text;
pub mod visualize;
