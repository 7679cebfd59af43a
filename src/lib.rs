#![doc = include_str!("../README.md")]

pub mod access;
pub mod bench_client;
pub mod cancel;
pub mod cli;
pub mod demo;
pub mod kinematics;
pub mod math;
pub mod qp;
pub mod redundancy;
pub mod robot;
pub mod service;
#[cfg(test)]
mod testing;
pub mod web;
pub mod world;
