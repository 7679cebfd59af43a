//! The page's assets, compiled into the binary: no build step, nothing fetched at run time.
//!
//! Served (`/`, `/view.js`, `/view.css`) the page polls the server's JSON at up to 30 Hz;
//! written by [`offline_page`] it carries a robot (and a world) in itself and plays back CSV
//! files the user opens.

use serde_json::Value;

/// The HTML of the served page.
pub const INDEX_HTML: &str = include_str!("assets/index.html");
/// The page's script.
pub const VIEW_JS: &str = include_str!("assets/view.js");
/// The page's style sheet.
pub const VIEW_CSS: &str = include_str!("assets/view.css");

/// JSON made safe inside a `<script>` element: `<`, `>` and `&` escaped as `\u00XX`, so no
/// name in a world can close the element.
fn script_json(v: &Value) -> String {
    v.to_string()
        .replace('<', "\\u003c")
        .replace('>', "\\u003e")
        .replace('&', "\\u0026")
}

/// A self-contained page for playing back `path`, `resolve` and `demo` CSV files of `robot`
/// (its [`robot_json`](crate::web::scene::robot_json)) in `world` (its
/// [`world_json`](crate::web::scene::world_json), if any): the script and style inlined and
/// the data in a JSON element the script reads instead of polling a server.
pub fn offline_page(robot: &Value, world: Option<&Value>) -> String {
    let data = serde_json::json!({ "robot": robot, "world": world });
    let head = format!(
        "<style>\n{VIEW_CSS}</style>\n<script id=\"offline\" type=\"application/json\">{}</script>",
        script_json(&data)
    );
    INDEX_HTML
        .replace("<link rel=\"stylesheet\" href=\"view.css\">", &head)
        .replace(
            "<script src=\"view.js\"></script>",
            &format!(
                "<script>\n{}</script>",
                VIEW_JS.replace("</script", "<\\/script")
            ),
        )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_offline_page_inlines_everything_and_escapes_names() {
        let robot = serde_json::json!({ "name": "r" });
        let world = serde_json::json!({ "obstacles": [{ "name": "</script><b>" }] });
        let page = offline_page(&robot, Some(&world));
        assert!(!page.contains("src=\"view.js\""));
        assert!(!page.contains("href=\"view.css\""));
        assert!(!page.contains("</script><b>"));
        assert!(page.contains("\\u003c/script\\u003e"));
        // The script reads the data back as it was.
        let start = page.find("application/json\">").unwrap() + "application/json\">".len();
        let end = start + page[start..].find("</script>").unwrap();
        let back: Value = serde_json::from_str(&page[start..end]).unwrap();
        assert_eq!(back["world"], world);
        assert_eq!(back["robot"], robot);
    }
}
