//! The editor's egui panels: the file bar, the config rows (left), the agent's view,
//! selection, warnings and test run (right), the status bar, and the dialogs.

use super::*;

fn config_row(ui: &mut egui::Ui, st: &mut EditState, widgets: &mut Widgets, p: &'static Param, value: String) {
    let key = p.name;
    let range = p.kind.range();
    ui.label(key).on_hover_text(format!("{}\nrange: {range}", p.meaning()));
    let mut edit: Option<Value> = None;
    match p.kind {
        Kind::Bool => {
            let mut b = value == "true";
            if ui.checkbox(&mut b, "").changed() {
                edit = Some(Value::Bool(b));
            }
        }
        Kind::Choice(names) => {
            let mut v = value.clone();
            egui::ComboBox::from_id_salt(key).selected_text(&v).show_ui(ui, |ui| {
                for n in names {
                    ui.selectable_value(&mut v, n.to_string(), *n);
                }
            });
            if v != value {
                edit = Some(Value::Str(v));
            }
        }
        _ => {
            let text = st.fields.texts.entry(key).or_insert_with(|| value.clone());
            let bad = st.fields.errors.contains_key(key);
            let mut te = egui::TextEdit::singleline(text).desired_width(90.0).id_salt(key);
            if bad {
                te = te.text_color(egui::Color32::LIGHT_RED);
            }
            let r = ui.add(te);
            widgets.0.insert(format!("config.{key}"), Vec2::new(r.rect.center().x, r.rect.center().y));
            if r.lost_focus() && *text != value {
                edit = Some(Value::parse(text.trim()));
            } else if !r.has_focus() && !bad && *text != value {
                *text = value.clone(); // follow undo/redo
            }
        }
    }
    ui.label(egui::RichText::new(range).small().weak());
    ui.end_row();
    if let Some(v) = edit {
        match st.ed.apply(Edit::Set(key.to_string(), v)) {
            Ok(()) => {
                st.fields.errors.remove(key);
                st.fields.texts.remove(key);
            }
            Err(e) => {
                st.fields.errors.insert(key, e.to_string());
            }
        }
    }
    if let Some(e) = st.fields.errors.get(key) {
        ui.label("");
        // Wrapped to the field's column, so that a long message does not widen the panel.
        ui.scope(|ui| {
            ui.set_max_width(240.0);
            ui.add(egui::Label::new(egui::RichText::new(e).color(egui::Color32::LIGHT_RED)).wrap());
        });
        ui.label("");
        ui.end_row();
    }
}

/// The editor's panels: the file bar, the config (left), the view, selection, warnings and
/// test run (right), the status bar, and the dialogs.
pub(super) fn ui(
    mut st: ResMut<EditState>,
    mut widgets: ResMut<Widgets>,
    mut table: ResMut<TableScene>,
    mut exit: MessageWriter<AppExit>,
    mut pass: UiPass,
) -> Result {
    let (ctx, mut root) = pass.begin("edit")?;
    let st = &mut *st;

    let top = egui::Panel::top("file").show(&mut root, |ui| file_bar(ui, st)).response.rect.height();

    let left = egui::Panel::left("config").resizable(true).default_size(390.0).show(&mut root, |ui| config_panel(ui, st, &mut widgets)).response.rect.width();

    let right = egui::Panel::right("side").resizable(true).default_size(320.0).show(&mut root, |ui| side_panel(ui, st, &mut table)).response.rect.width();

    let bottom = egui::Panel::bottom("status").show(&mut root, |ui| status_bar(ui, st)).response.rect.height();

    save_as_dialog(&ctx, st);
    quit_dialog(&ctx, st, &mut exit);

    pass.end(&ctx, left, right, top, bottom);
    Ok(())
}

/// Undo, redo, save, and the clutter commands.
fn file_bar(ui: &mut egui::Ui, st: &mut EditState) {
    ui.horizontal(|ui| {
        let name = st.ed.path().map_or("untitled".into(), |p| p.display().to_string());
        ui.strong(format!("{name}{}", if st.ed.is_dirty() { " •" } else { "" }));
        ui.separator();
        let testing = st.test.live.is_some();
        ui.add_enabled_ui(!testing, |ui| {
            if ui.add_enabled(st.ed.can_undo(), egui::Button::new("undo")).on_hover_text("Ctrl+Z").clicked() {
                st.ed.undo();
            }
            if ui.add_enabled(st.ed.can_redo(), egui::Button::new("redo")).on_hover_text("Ctrl+Y").clicked() {
                st.ed.redo();
            }
            if ui.button("save").on_hover_text("Ctrl+S").clicked() {
                if st.ed.path().is_some() {
                    save(st, None);
                } else {
                    st.save_as = Some("levels/untitled.ron".into());
                }
            }
            if ui.button("save as…").on_hover_text("Ctrl+Shift+S").clicked() {
                st.save_as = Some(st.ed.path().map_or("levels/untitled.ron".into(), |p| p.display().to_string()));
            }
            ui.separator();
            if ui.button("add clutter").on_hover_text("A (at the pointer)").clicked() {
                st.apply(Edit::AddClutter(ClutterItem { x: 400.0, y: 400.0, angle: 0.0, w: 40.0, h: 40.0, mass: None }));
            }
            let clutter_sel = matches!(st.selected, Some(Target::Clutter(_)));
            if ui.add_enabled(clutter_sel, egui::Button::new("duplicate")).on_hover_text("Ctrl+D").clicked()
                && let Some(Target::Clutter(i)) = st.selected
            {
                st.apply(Edit::DuplicateClutter(i));
            }
            if ui.add_enabled(clutter_sel, egui::Button::new("delete")).on_hover_text("Delete").clicked()
                && let Some(Target::Clutter(i)) = st.selected
            {
                st.apply(Edit::DeleteClutter(i));
                st.selected = None;
            }
        });
        ui.separator();
        ui.label("Shift: snap to 10 px / 15°");
    });
}

/// The level's name and a row per parameter (SPEC §7).
fn config_panel(ui: &mut egui::Ui, st: &mut EditState, widgets: &mut Widgets) {
    egui::ScrollArea::vertical().show(ui, |ui| {
        ui.heading("Level");
        ui.label(format!("name: {}", st.ed.level().name));
        ui.separator();
        ui.heading("Config (SPEC §7)");
        ui.add_enabled_ui(st.test.live.is_none(), |ui| {
            egui::Grid::new("config").num_columns(3).striped(true).show(ui, |ui| {
                for (p, (_, v)) in PARAMS.iter().zip(st.ed.level().config.pairs()) {
                    config_row(ui, st, widgets, p, v);
                }
            });
        });
        if st.ed.level().config.randomise {
            ui.separator();
            ui.label("Randomised: every episode draws its own layout.");
            ui.horizontal(|ui| {
                if ui.button("roll").on_hover_text("preview the next episode seed").clicked() {
                    st.preview_seed = crate::util::splitmix64(st.preview_seed);
                }
                ui.label(format!("preview seed {}", st.preview_seed));
            });
        }
        ui.separator();
        ui.label(egui::RichText::new("Values take effect on Enter or when the field loses focus; a refused value stays red with the reason.").small());
    });
}

/// The agent's view, the selection, the warnings and the test run (or, during one, its panel).
fn side_panel(ui: &mut egui::Ui, st: &mut EditState, table: &mut TableScene) {
    egui::ScrollArea::vertical().show(ui, |ui| {
        if let Some(live) = st.live() {
            ui.heading("Test run");
            let mut agent_view = table.agent_view;
            live.panel(ui, &mut agent_view);
            table.agent_view = agent_view;
            if ui.button("stop (Esc): back to editing").clicked() {
                stop_test(st);
            }
            return;
        }
        ui.heading("Agent's view");
        ui.label(format!("after reset and no-ops, episode seed {}", st.obs.seed));
        let img = st.obs.frame.as_ref().and_then(|(f, c)| crate::window::color_image(f, *c));
        show_frame(ui, &mut st.obs.tex, "edit-obs", img, 252.0);
        if let Some(e) = &st.obs.error {
            ui.colored_label(egui::Color32::LIGHT_RED, e);
        }
        ui.separator();
        ui.heading("Selection");
        match st.selected.and_then(|t| body(st.ed.level(), t).map(|b| (t, b))) {
            Some((t, (c, a, w, h))) => {
                ui.label(format!("{}: x {:.1}, y {:.1}, angle {:.1}°", t, c.x, c.y, a.to_degrees()));
                if let Target::Clutter(_) = t {
                    ui.label(format!("size {w:.1} × {h:.1} px"));
                }
            }
            None => {
                ui.label("none: click a body");
            }
        }
        ui.separator();
        ui.heading("Warnings");
        let warnings = st.ed.warnings();
        if warnings.is_empty() {
            ui.label("none");
        }
        for w in warnings {
            let text = match w {
                Warning::Overlap(a, b) => format!("{a} overlaps {b}"),
                Warning::OutOfBounds(n) => format!("{n} is outside the world (saving is refused)"),
            };
            ui.colored_label(egui::Color32::from_rgb(255, 170, 60), text);
        }
        ui.separator();
        ui.heading("Test run");
        ui.horizontal(|ui| {
            ui.selectable_value(&mut st.test.driver, Driver::Keyboard, "keyboard");
            ui.selectable_value(&mut st.test.driver, Driver::Random, "random");
            ui.selectable_value(&mut st.test.driver, Driver::Expert, "expert");
            let onnx = matches!(st.test.driver, Driver::Onnx(_));
            if ui.selectable_label(onnx, "ONNX").clicked() && !onnx {
                st.test.driver = Driver::Onnx("models/".into());
            }
        });
        if let Driver::Onnx(p) = &mut st.test.driver {
            ui.add(egui::TextEdit::singleline(p).hint_text("model.onnx"));
        }
        ui.horizontal(|ui| {
            let mut on = st.test.record.is_some();
            if ui.checkbox(&mut on, "record to").changed() {
                let name = &st.ed.level().name;
                st.test.record = on.then(|| format!("{}-test.mcap", if name.is_empty() { "level" } else { name }));
            }
            if let Some(p) = &mut st.test.record {
                ui.add(egui::TextEdit::singleline(p).hint_text("run.mcap"));
            }
        });
        if ui.button("▶ test run (F5)").clicked() {
            start_test(st);
        }
    });
}

/// The last message and the pointer's world position.
fn status_bar(ui: &mut egui::Ui, st: &mut EditState) {
    ui.horizontal(|ui| {
        match &st.status {
            Some((true, m)) => ui.colored_label(egui::Color32::LIGHT_GREEN, m),
            Some((false, m)) => ui.colored_label(egui::Color32::LIGHT_RED, m),
            None => ui.label(""),
        };
        if let Some(p) = st.cursor {
            ui.with_layout(egui::Layout::right_to_left(egui::Align::Center), |ui| ui.monospace(format!("x {:6.1}  y {:6.1}", p.x, p.y)));
        }
    });
}

/// The "save as" dialog, while one is open.
fn save_as_dialog(ctx: &egui::Context, st: &mut EditState) {
    if let Some(mut path) = st.save_as.take() {
        let mut keep = true;
        egui::Modal::new(egui::Id::new("save-as")).show(ctx, |ui| {
            ui.heading("Save as");
            let r = ui.add(egui::TextEdit::singleline(&mut path).desired_width(360.0));
            r.request_focus();
            ui.horizontal(|ui| {
                if ui.button("save").clicked() || (r.lost_focus() && ui.input(|i| i.key_pressed(egui::Key::Enter))) {
                    save(st, Some(PathBuf::from(path.trim())));
                    keep = false;
                }
                if ui.button("cancel").clicked() || ui.input(|i| i.key_pressed(egui::Key::Escape)) {
                    keep = false;
                }
            });
        });
        if keep {
            st.save_as = Some(path);
        }
    }
}

/// The "unsaved changes" dialog that a quit request opens.
fn quit_dialog(ctx: &egui::Context, st: &mut EditState, exit: &mut MessageWriter<AppExit>) {
    if st.quit_dialog {
        egui::Modal::new(egui::Id::new("quit")).show(ctx, |ui| {
            ui.heading("Unsaved changes");
            ui.label(format!("{} has changes that are not saved.", st.ed.path().map_or("The level".into(), |p| p.display().to_string())));
            ui.horizontal(|ui| {
                if ui.button("save and quit").clicked() {
                    if st.ed.path().is_some() {
                        save(st, None);
                        if !st.ed.is_dirty() {
                            exit.write(AppExit::Success);
                        }
                    } else {
                        st.save_as = Some("levels/untitled.ron".into());
                    }
                    st.quit_dialog = false;
                }
                if ui.button("discard changes and quit").clicked() {
                    exit.write(AppExit::Success);
                }
                if ui.button("cancel").clicked() {
                    st.quit_dialog = false;
                }
            });
        });
    }
}
