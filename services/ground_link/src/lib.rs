//! ground_link
