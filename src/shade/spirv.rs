//! The few facts of a SPIR-V module that [`super::ShaderNet::check_module`]
//! compares with the interface: variable names, their descriptor sets and
//! bindings, and the default values of specialization constants. Read off
//! the module's instruction stream directly: naga's SPIR-V front end drops
//! specialization ids (and knows only compute entry points' resources as
//! nbf's kernels use them), while these four instructions are stable parts
//! of the format.

use std::collections::HashMap;

const MAGIC: u32 = 0x0723_0203;
const OP_NAME: u32 = 5;
const OP_SPEC_CONSTANT_TRUE: u32 = 48;
const OP_SPEC_CONSTANT_FALSE: u32 = 49;
const OP_SPEC_CONSTANT: u32 = 50;
const OP_VARIABLE: u32 = 59;
const OP_DECORATE: u32 = 71;
/// The storage class of texel buffers, images and samplers.
pub(crate) const STORAGE_CLASS_UNIFORM_CONSTANT: u32 = 0;
const DECORATION_SPEC_ID: u32 = 1;
const DECORATION_BINDING: u32 = 33;
const DECORATION_DESCRIPTOR_SET: u32 = 34;

/// What a module says about its names, bindings and specialization constants.
#[derive(Debug, Default)]
pub(crate) struct ModuleFacts {
    /// Result id → debug name.
    names: HashMap<u32, String>,
    /// Result id → (descriptor set, binding), either possibly missing.
    sets: HashMap<u32, u32>,
    bindings: HashMap<u32, u32>,
    /// Specialization id → result id.
    spec_ids: HashMap<u32, u32>,
    /// Result id → first word of the default value (booleans as 0 or 1).
    spec_defaults: HashMap<u32, u32>,
    /// Variable id → storage class.
    storage_classes: HashMap<u32, u32>,
}

impl ModuleFacts {
    /// Scans a module; `None` where the bytes are not a SPIR-V module
    /// (wrong length or magic, an instruction running past the end).
    pub(crate) fn scan(spv: &[u8]) -> Option<ModuleFacts> {
        if spv.len() < 20 || !spv.len().is_multiple_of(4) {
            return None;
        }
        let words: Vec<u32> = spv
            .chunks_exact(4)
            .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        if words[0] != MAGIC {
            return None;
        }
        let mut f = ModuleFacts::default();
        let mut i = 5;
        while i < words.len() {
            let count = (words[i] >> 16) as usize;
            let op = words[i] & 0xffff;
            if count == 0 || i + count > words.len() {
                return None;
            }
            f.instruction(op, &words[i + 1..i + count]);
            i += count;
        }
        Some(f)
    }

    fn instruction(&mut self, op: u32, a: &[u32]) {
        match (op, a) {
            (OP_NAME, [target, name @ ..]) => {
                self.names.insert(*target, literal_string(name));
            }
            (OP_DECORATE, [target, DECORATION_SPEC_ID, id, ..]) => {
                self.spec_ids.insert(*id, *target);
            }
            (OP_DECORATE, [target, DECORATION_BINDING, b, ..]) => {
                self.bindings.insert(*target, *b);
            }
            (OP_DECORATE, [target, DECORATION_DESCRIPTOR_SET, s, ..]) => {
                self.sets.insert(*target, *s);
            }
            (OP_SPEC_CONSTANT, [_ty, id, value, ..]) => {
                self.spec_defaults.insert(*id, *value);
            }
            (OP_VARIABLE, [_ty, id, class, ..]) => {
                self.storage_classes.insert(*id, *class);
            }
            (OP_SPEC_CONSTANT_TRUE, [_ty, id]) => {
                self.spec_defaults.insert(*id, 1);
            }
            (OP_SPEC_CONSTANT_FALSE, [_ty, id]) => {
                self.spec_defaults.insert(*id, 0);
            }
            _ => {}
        }
    }

    /// The (set, binding) of the object named `name` (`None` where the
    /// module names nothing so); a missing decoration reads as `None`.
    pub(crate) fn binding_of(&self, name: &str) -> Option<(Option<u32>, Option<u32>)> {
        let id = self.bound_variable(name)?;
        Some((self.sets.get(&id).copied(), self.bindings.get(&id).copied()))
    }

    /// The storage class of the bound variable named `name`.
    pub(crate) fn storage_class_of(&self, name: &str) -> Option<u32> {
        self.storage_classes
            .get(&self.bound_variable(name)?)
            .copied()
    }

    fn bound_variable(&self, name: &str) -> Option<u32> {
        self.names
            .iter()
            .filter(|(id, n)| n.as_str() == name && self.bindings.contains_key(id))
            .map(|(id, _)| *id)
            .next()
    }

    /// The default value of specialization constant `spec_id` (its first
    /// word), `None` where the module declares none with that id.
    pub(crate) fn spec_default(&self, spec_id: u32) -> Option<u32> {
        let id = self.spec_ids.get(&spec_id)?;
        self.spec_defaults.get(id).copied()
    }

    /// Whether the module declares a specialization constant `spec_id`.
    pub(crate) fn has_spec(&self, spec_id: u32) -> bool {
        self.spec_ids.contains_key(&spec_id)
    }
}

/// A SPIR-V literal string: UTF-8 bytes, little-endian in words, ended by NUL.
fn literal_string(words: &[u32]) -> String {
    let bytes: Vec<u8> = words
        .iter()
        .flat_map(|w| w.to_le_bytes())
        .take_while(|&b| b != 0)
        .collect();
    String::from_utf8_lossy(&bytes).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn module(body: &[u32]) -> Vec<u8> {
        let mut w = vec![MAGIC, 0x0001_0500, 0, 100, 0];
        w.extend_from_slice(body);
        w.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    #[test]
    fn reads_names_bindings_and_spec_defaults() {
        let name = u32::from_le_bytes(*b"nbf_");
        let name2 = u32::from_le_bytes([b'w', 0, 0, 0]);
        let spv = module(&[
            (4 << 16) | OP_NAME,
            7,
            name,
            name2,
            (4 << 16) | OP_DECORATE,
            7,
            DECORATION_DESCRIPTOR_SET,
            1,
            (4 << 16) | OP_DECORATE,
            7,
            DECORATION_BINDING,
            3,
            (4 << 16) | OP_VARIABLE,
            5,
            7,
            12,
            (4 << 16) | OP_DECORATE,
            9,
            DECORATION_SPEC_ID,
            20,
            (4 << 16) | OP_SPEC_CONSTANT,
            2,
            9,
            16,
        ]);
        let f = ModuleFacts::scan(&spv).unwrap();
        assert_eq!(f.binding_of("nbf_w"), Some((Some(1), Some(3))));
        assert_eq!(f.binding_of("nbf_b"), None);
        assert_eq!(f.storage_class_of("nbf_w"), Some(12));
        assert_eq!(f.spec_default(20), Some(16));
        assert!(f.has_spec(20) && !f.has_spec(21));
    }

    #[test]
    fn refuses_what_is_not_a_module() {
        assert!(ModuleFacts::scan(b"not spir-v at all!!!").is_none());
        // An instruction that claims more words than there are.
        assert!(ModuleFacts::scan(&module(&[(9 << 16) | OP_NAME, 1])).is_none());
        assert!(ModuleFacts::scan(&module(&[0])).is_none());
    }
}
