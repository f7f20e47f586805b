//! The CoFL fusion stack, query decoder and heads.
