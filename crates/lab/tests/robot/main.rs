//! The lab's commands end to end: `lore-lab eval --robot` and `lore-lab bench` as child processes, each
//! starting real `lore serve` processes of this build. Tests skip without `../shared/data`.

mod bench_command;
mod robot_eval;
