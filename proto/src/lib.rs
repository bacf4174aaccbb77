//! # proto: the ttpi wire protocol
//!
//! Messages between the coordinator and its workers, their key expressions and their
//! encoding. Not written yet: the distributed job system is a later milestone. Everything
//! that encodes or decodes bytes will live in this crate, behind one module.
