//! Elastic-foundation contact.
